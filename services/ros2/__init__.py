"""The ROS 2 bridge (``python -m services.ros2``): the hand on rmw_zenoh's wire format."""
