"""The safety layer between every command source and the base: twist mux, velocity smoother,
collision monitor on the raw scan (see docs/safety.md). Imports only numpy, msgpack and zenoh
(it runs on the Raspberry Pi next to the driver)."""
