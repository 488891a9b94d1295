# The demo stack: wind forecast, replanner, rosbridge endpoint with the driver display, and a simulated train that drives by the advice in
# accelerated simulated time. `train-advisory stack --config config/stack/demo.yaml`
# (`train-advisory demo` runs this and prints a summary).
# The one definition of the demo's node set: `train-advisory demo` loads this file and only adds
# what its command line sets (the bridge's port; the simulated train's rate, summary file and
# exit_on_arrival; ROS_DOMAIN_ID). docker/stack.yaml and config/launch/advisory.launch.py are
# checked against it (tests/app/test_deploy_files.py), with their differences listed there.
nodes:
  - name: wind
    command: [train-advisory-wind, --ros-args, --params-file, config/nodes.yaml]
    restart: true
  - name: replanner
    command: [train-advisory-replanner, --ros-args, --params-file, config/nodes.yaml]
    restart: true
  - name: rosbridge          # the driver display on http://127.0.0.1:9090/, rosbridge v2 on ws://127.0.0.1:9090
    command: [train-advisory-bridge, --ros-args, --params-file, config/nodes.yaml]
    restart: true
  - name: simulated_train
    command: [train-advisory-simulated-train, --ros-args, --params-file, config/nodes.yaml]
    restart: false
    exit_stack: true
