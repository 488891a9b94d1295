# The stack as the container runs it (docker/compose.yaml): config/stack/demo.yaml with the bridge
# listening on all interfaces inside the container (compose publishes it on the host's 127.0.0.1)
# and the simulated train kept serving after it has stopped (so it does not end the stack).
# tests/app/test_deploy_files.py checks that this is demo.yaml plus exactly these differences.
nodes:
  - name: wind
    command: [train-advisory-wind, --ros-args, --params-file, config/nodes.yaml]
    restart: true
  - name: replanner
    command: [train-advisory-replanner, --ros-args, --params-file, config/nodes.yaml]
    restart: true
  - name: rosbridge
    command: [train-advisory-bridge, --ros-args, --params-file, config/nodes.yaml, -p, "host:=0.0.0.0"]
    restart: true
  - name: simulated_train
    command: [train-advisory-simulated-train, --ros-args, --params-file, config/nodes.yaml, -p, "exit_on_arrival:=false"]
    restart: false
