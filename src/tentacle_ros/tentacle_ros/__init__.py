"""What every node of the lab shares: DDS settings, parameters, QoS, spin_node, conversions, diagnostics."""
