"""Forward models of the tentacle (docs/physics.md), one module each, behind one interface.

``get_model("elastica")`` returns the model object; each module defines ``MODEL``. Imports are lazy so
that the cheap models do not pay for scikit-fem or torch.
"""

from __future__ import annotations

import importlib

from tentacle_core.physics.base import BatchResult, ForwardModel, ForwardResult, InputError, check_inputs

#: model name -> module that defines ``MODEL``, cheapest first
MODEL_MODULES = {
    "linear": "linear",
    "elastica": "elastica",
    "multifidelity": "multifidelity",  # elastica + a correction learned from fem3d data
    "fem2d": "fem2d",
    "fem3d": "fem3d",
}


def get_model(name: str) -> ForwardModel:
    """The forward model called ``name``.

    Raises:
        InputError: no model has that name.
    """
    if name not in MODEL_MODULES:
        known = ", ".join([*MODEL_MODULES, "auto"])
        raise InputError(f"unknown model '{name}': expected one of {known}")
    module = importlib.import_module(f"{__name__}.{MODEL_MODULES[name]}")
    return module.MODEL


__all__ = [
    "BatchResult",
    "ForwardModel",
    "ForwardResult",
    "InputError",
    "MODEL_MODULES",
    "check_inputs",
    "get_model",
]
