"""The reconstruction stages (``polysim.pipeline`` wires them)."""
