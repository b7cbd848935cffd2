"""Bus tools for ROS habits and interop (docs/deploy.md):

status.py  `lasernav status`   alive services, each key's rate / kB/s / age; `--check SERVICE` (healthchecks)
echo.py    `lasernav echo`     messages on a key as JSON lines
hz.py      `lasernav hz`       publishing rate of a key (like `ros2 topic hz`)
goal.py    `lasernav goal`     send a navigation goal; cancel.py `lasernav cancel`
zenoh_cli_codec.py             msgpack codec for the `zenoh` CLI (PyPI zenoh-cli entry points)
"""
