# rosdep rules for the two PyPI-only dependencies of wmr_etc_controller (no rosdistro keys).
# Use:  echo "yaml file://$PWD/rosdep/wmr.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/10-wmr.list
#       rosdep update
python3-mcap-pip:
  debian:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
python3-rosbags-pip:
  debian:
    pip:
      packages: [rosbags]
  ubuntu:
    pip:
      packages: [rosbags]
