"""ROS 2 nodes of the controller side: thin rclpy wrappers over the ROS-free core.

planner_node, observer_node, controller_node (one executable each), composed (all nodes of
a run in one process), common (topics, QoS, message <-> array helpers, the lockstep
protocol), urdf (the arm's URDF from the Config). The plant node is uam_sim.ros.plant_node.
"""
