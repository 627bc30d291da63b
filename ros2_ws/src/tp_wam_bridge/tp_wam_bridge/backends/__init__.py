"""Hardware backends behind one interface (`base.Backend`): sim, udp, barrett_ros2."""
