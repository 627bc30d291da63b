"""The simulated WAM cell (ROS-free): dynamics, hand, mug-hang scene, cameras, scripted teleoperator,
lockstep runner and the demo bag writer."""
