# rosdep rules for the dependencies of the WMR packages that rosdistro's own rules may lack:
# mcap and rosbags are PyPI-only (wmr_bag), threadpoolctl is a Debian/Ubuntu package
# (python3-threadpoolctl, wmr_planner) that older rosdistro snapshots have no key for.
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
python3-threadpoolctl:
  debian: [python3-threadpoolctl]
  ubuntu: [python3-threadpoolctl]
