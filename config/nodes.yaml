# Default parameters of the stack's nodes (ROS 2 params file: node_name: ros__parameters:).
# Every node also takes `--ros-args -p name:=value` and `--params-file FILE`.
replanner:
  ros__parameters:
    use_sim_time: true
    journey_file: ""          # "" = config/journeys/besancon_belfort.yaml
    departure_time_s: 0.0
    segment_length_m: 200.0
    initial_budget_s: 20.0    # wall-clock budget of the first plan
    replan_budget_s: 0.45     # wall-clock budget of each replan (a warm phase search; p95 <= 0.5 s)
    replan_period_s: 20.0     # clock seconds between periodic replans
    drift_time_s: 5.0
    drift_speed_mps: 3.0
    stale_after_s: 3.0
    time_reserve_s: 3.0       # plans aim to arrive this early: the driver's losses come out of it, not the schedule
    clock_jump_back_s: 1.0    # the clock stepping back by more is a clock fault (a bag replayed in a loop)
    clock_jump_forward_s: 300.0   # forward by more (a busy node skips /clock messages: seconds are normal)
    advice_period_s: 0.5      # replan decisions this often; the advice follows each train state
    advice_lead_s: 1.0        # a change of phase is advised this long before its point (a driver's reaction; 0: at once)
    calibration_file: ""      # calibrate's report.json (or bundled): each plan's on-time probability in the advice
    on_time_draws: 500
    on_time_period_s: 60.0
    worker_threads: 1
simulated_train:
  ros__parameters:
    journey_file: ""
    rate: 10.0                # simulated seconds per wall second
    dt_s: 0.5
    speed_gain_per_mps: 0.1
    reaction_delay_s: 1.0     # a person acts on an advice this long after it is shown (simulated s; 0: a controller)
    speed_band_mps: 0.5       # and corrects the speed only when off the advised one by more (0: a controller)
    advice_timeout_s: 1.5     # no advice for longer (simulated s): the driver keeps to the plan shown last
    exit_on_arrival: true
recorder:
  ros__parameters:
    # output_dir: required, -p output_dir:=FOLDER (if FOLDER exists: FOLDER_1, FOLDER_2...)
    topics: [/train/state, /train/energy, /wind/forecast, /advisory/advice]
    flush_period_s: 0.5       # data fsynced and metadata.yaml rewritten this often (at most 1 s)
wind:
  ros__parameters:
    use_sim_time: true
    wind_file: ""             # "" = calm
rosbridge:
  ros__parameters:
    host: 127.0.0.1           # this machine only; an onboard display on another host needs its address
    port: 9090                # rosbridge's default; the driver display is served on the same port
    readable_topics: [/train/state, /train/energy, /wind/forecast, /journey, /advisory/plan, /advisory/advice, /diagnostics]
    writable_topics: [/journey]   # consumers are read-only except for a new journey
    max_frame_bytes: 65536
    max_messages_per_s: 50.0
    max_clients: 200
    reserved_display_slots: 4     # beyond max_clients, for the driver display's own origin only
    max_clients_per_origin: 100   # clients without an Origin (roslibpy, tools) count as one origin
    max_queue_length: 100
    handoff_queue: 1000           # ROS messages waiting for the websocket side (oldest dropped, counted)
    diagnostics_period_s: 2.0     # the bridge's status (train_advisory/rosbridge) on /diagnostics
    # Browsers: only the display's own origin (http://<Host>) may connect; other pages get HTTP 403.
    # allowed_origins: ["http://dashboard.example:8080"] # more browser origins (scheme://host[:port])
    # allowed_hosts: [das.train.example]                 # Host names besides 127.0.0.1, localhost, ::1, host
    write_token: ""               # set: publishing /journey needs {"op": "auth", "mac": TOKEN} first
foxglove:                         # the Foxglove WebSocket endpoint (demo/stack --foxglove-port PORT); read-only
  ros__parameters:
    host: 127.0.0.1               # this machine only
    port: 8765                    # Foxglove's default; --foxglove-port sets it
    topics: [/train/state, /train/energy, /wind/forecast, /journey, /advisory/plan, /advisory/advice, /diagnostics]
    max_frame_bytes: 65536
    max_messages_per_s: 50.0
    max_clients: 32
    max_clients_per_origin: 32    # clients without an Origin (Foxglove/Lichtblick desktop, tools) count as one
    queue_length: 100             # per client and subscription; a slow client loses its oldest messages
    handoff_queue: 1000
    diagnostics_period_s: 2.0     # the endpoint's status (train_advisory/foxglove) on /diagnostics
    # Browsers: no page may connect unless its origin is listed (the endpoint serves none of its own).
    # allowed_origins: ["https://app.foxglove.dev"]      # the Foxglove web app (--foxglove-origin)
    allow_null_origin: false      # true: also Origin null/file:// (a viewer whose page is a local file; any
                                  # page's sandboxed iframe sends null too) (--foxglove-allow-null-origin)
