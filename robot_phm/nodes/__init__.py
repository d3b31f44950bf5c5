"""rclpy nodes of the graph: thin adapters between messages and the pure code below."""
