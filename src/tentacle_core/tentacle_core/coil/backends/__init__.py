"""Backends the coil driver can use, by name (the node's ``backend`` parameter).

Adding a hardware backend (a serial/SCPI supply) needs no change to the node:

1. Write a subclass of :class:`~tentacle_core.coil.backends.base.CoilBackend` (for instance in
   ``tentacle_core/coil/backends/scpi.py`` or in a package of your own) that implements ``enable``,
   ``disable``, ``set_currents`` and ``poll`` with the semantics in ``base.py``; raise
   ``BackendError`` / ``BackendDisconnected`` on failure and list the instrument's own fault flags in
   ``CoilReading.faults``. Its options come from ``backends: <name>:`` in ``config/coil.yaml``
   (port, baud rate, ...).
2. Make it reachable by name: either add ``"<name>": "module.path:ClassName"`` to ``BACKENDS``
   below, or call :func:`register_backend` before the node configures, or give the node the
   dotted path directly: ``-p backend:=my_pkg.my_module:MySupply``.
3. Start the node with ``-p backend:=<name>``; the limits, ramps and faults stay where they are.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from tentacle_core.coil.backends.base import BackendDisconnected, BackendError, CoilBackend, CoilReading
from tentacle_core.coil.helmholtz import CoilConfig

BackendFactory = Callable[[CoilConfig, dict[str, Any]], CoilBackend]

#: name -> "module:Class" (imported on first use) or a factory
BACKENDS: dict[str, str | BackendFactory] = {
    "sim": "tentacle_core.coil.backends.sim:SimCoilBackend",
    "scpi": "tentacle_core.coil.backends.scpi:ScpiCoilBackend",
}


class UnknownBackendError(LookupError):
    """No backend of that name; the message lists the known ones."""


def register_backend(name: str, factory: str | BackendFactory) -> None:
    """Make a backend available under ``name`` (a ``"module:Class"`` path or a factory)."""
    BACKENDS[name] = factory


def _resolve(spec: str) -> BackendFactory:
    module_name, _, attr = spec.partition(":")
    if not attr:
        raise UnknownBackendError(f"backend path {spec!r}: expected 'package.module:ClassName'")
    try:
        module = importlib.import_module(module_name)
        return getattr(module, attr)
    except (ImportError, AttributeError) as exc:
        raise UnknownBackendError(f"backend {spec!r} cannot be imported: {exc}") from exc


def create_backend(name: str, config: CoilConfig) -> CoilBackend:
    """Instantiate the backend ``name`` (a registry entry or a ``module:Class`` path).

    Its options are ``config.backends[name]`` (empty if the YAML has none).

    Raises:
        UnknownBackendError: ``name`` is neither registered nor an importable path.
    """
    entry = BACKENDS.get(name)
    if entry is None and ":" not in name:
        known = ", ".join(sorted(BACKENDS))
        raise UnknownBackendError(f"unknown coil backend {name!r}: known are {known}, or give 'module:Class'")
    factory = _resolve(entry if isinstance(entry, str) else name) if not callable(entry) else entry
    backend = factory(config, config.backends.get(name, {}))
    if not isinstance(backend, CoilBackend):
        raise UnknownBackendError(f"backend {name!r} did not produce a CoilBackend (got {type(backend).__name__})")
    return backend


__all__ = [
    "BACKENDS",
    "BackendDisconnected",
    "BackendError",
    "CoilBackend",
    "CoilReading",
    "UnknownBackendError",
    "create_backend",
    "register_backend",
]
