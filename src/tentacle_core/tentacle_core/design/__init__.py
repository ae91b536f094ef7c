"""Inverse statics: the surrogate, the paper's network and the design solver (the babble dataset they learn from is physics.dataset)."""
