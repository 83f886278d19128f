"""Checks of polysim's outputs: ``fidelity`` (the parts against their input)."""
