"""The Helmholtz coil: its model, thermal model, limits, ramp controller and backends."""
