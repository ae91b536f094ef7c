"""Inverse statics: the babble dataset, the surrogate, the paper's network and the design solver."""
