"""ROS 2 adapters of empose: node logic as plain classes over an abstract runtime (rclpy or DDS)."""
