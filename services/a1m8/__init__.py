"""Slamtec RPLIDAR A1M8: protocol codec (protocol, nodes, stream), serial driver, service, emulator, bench.

The codec modules are pure (numpy only); ``driver`` adds pyserial; ``service`` the bus. None of
them import OpenCV or Textual, so the driver runs on a Raspberry Pi with requirements-pi.txt.
"""
