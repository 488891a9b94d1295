# Default parameters of the stack's nodes (ROS 2 params file: node_name: ros__parameters:).
# Every node also takes `--ros-args -p name:=value` and `--params-file FILE`.
replanner:
  ros__parameters:
    use_sim_time: true
    journey_file: ""          # "" = config/journeys/besancon_belfort.yaml
    departure_time_s: 0.0
    segment_length_m: 200.0
    initial_budget_s: 20.0    # wall-clock budget of the first plan
    replan_budget_s: 1.0      # wall-clock budget of each replan
    replan_period_s: 20.0     # clock seconds between periodic replans
    drift_time_s: 5.0
    drift_speed_mps: 3.0
    stale_after_s: 3.0
    advice_period_s: 0.5
    worker_threads: 1
simulated_train:
  ros__parameters:
    journey_file: ""
    rate: 10.0                # simulated seconds per wall second
    dt_s: 0.5
    speed_gain_per_mps: 0.1
    advice_timeout_s: 5.0
    exit_on_arrival: true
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
    max_queue_length: 100
