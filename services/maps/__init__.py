"""Map files: loading and saving ROS map_server maps (PGM/PNG + YAML), the bundled maps."""
