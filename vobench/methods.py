"""The single registry of methods: name -> :class:`vobench.method_api.Method` instance.

Three ways in, all through :func:`register_method` (the built-in methods take the first):

* ``register_method(MyMethod)`` from Python (a notebook, a script, a package's import);
* an entry point in the ``vobench.methods`` group of an installed distribution, e.g. in its
  ``pyproject.toml``: ``[project.entry-points."vobench.methods"] mine = "my_pkg.vo:MyMethod"``
  (the entry point's name must equal the class's ``name``); loaded on the first lookup;
* ``--method my_pkg.vo:MyMethod`` (any :func:`get_method` call): imported and registered then.

The contract itself (``Method``, ``MethodResult``, ``Status``, ``Alignment``, ...) lives in
:mod:`vobench.method_api` and is re-exported here.
"""

from __future__ import annotations

import importlib
import inspect

from vobench.errors import ConfigError
from vobench.method_api import (
    FINISHED,
    STATUSES,
    Alignment,
    Artifact,
    ArtifactKind,
    Method,
    MethodResult,
    RunContext,
    Status,
)

__all__ = ["ENTRY_POINT_GROUP", "REGISTRY", "register_method", "unregister_method", "get_method",
           "available_methods", "Method", "MethodResult", "RunContext", "Status", "Alignment", "Artifact",
           "ArtifactKind", "STATUSES", "FINISHED"]

#: the entry-point group plugins declare their methods in
ENTRY_POINT_GROUP = "vobench.methods"

#: name -> method instance (filled by :func:`register_method`; plugins are added on first lookup)
REGISTRY: dict[str, Method] = {}

_plugins_loaded = False


def register_method(method, *, replace: bool = False) -> Method:
    """Register a :class:`Method` subclass (instantiated without arguments) or instance.

    Returns the registered instance. Raises ConfigError when it is not a Method, has no name or
    ``config_class``, an unknown alignment, or a name already taken by another class (unless
    ``replace``); registering the same class again is a no-op.
    """
    instance = method() if inspect.isclass(method) and issubclass(method, Method) else method
    if not isinstance(instance, Method):
        raise ConfigError(f"{method!r} is not a vobench.method_api.Method (subclass it and implement run())")
    where = f"{type(instance).__module__}.{type(instance).__qualname__}"
    name = instance.name
    if not isinstance(name, str) or not name or "/" in name or ":" in name or name.startswith("."):
        raise ConfigError(f"method {where}: 'name' must be a non-empty folder name without '/' or ':', got {name!r}")
    if type(instance).run is Method.run:
        raise ConfigError(f"method {name} ({where}) does not implement run(sequence, config, context)")
    static = inspect.getattr_static(type(instance), "config_class", None)
    if static is None:
        raise ConfigError(f"method {name} ({where}) has no config_class (a dataclass of its settings)")
    import dataclasses

    # a property imports its class on first use (the built-ins: listing methods imports no torch)
    if not isinstance(static, property) and not (inspect.isclass(static) and dataclasses.is_dataclass(static)):
        raise ConfigError(f"method {name} ({where}): config_class must be a dataclass, got {static!r}")
    try:
        Alignment(instance.alignment)
    except ValueError:
        raise ConfigError(f"method {name} ({where}): alignment must be one of "
                          f"{', '.join(a.value for a in Alignment)}, got {instance.alignment!r}") from None
    kinds = [a.kind for a in instance.artifacts]
    if len(kinds) != len(set(kinds)):
        raise ConfigError(f"method {name} ({where}): at most one artifact of each kind")
    old = REGISTRY.get(name)
    if old is not None and type(old) is not type(instance) and not replace:
        raise ConfigError(f"method name {name!r} is taken by {type(old).__module__}.{type(old).__qualname__}; "
                          f"choose another name for {where}")
    REGISTRY[name] = instance
    return instance


def unregister_method(name: str) -> None:
    """Remove ``name`` from the registry (tests; a user replacing a method)."""
    REGISTRY.pop(name, None)


def _load_plugins() -> None:
    """Register every method of the ``vobench.methods`` entry-point group (once per process)."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in REGISTRY:
            continue
        try:
            obj = ep.load()
        except Exception as exc:  # noqa: BLE001 - a broken plugin is named, never a traceback
            raise ConfigError(f"entry point {ep.name} = {ep.value} ({ENTRY_POINT_GROUP}) failed to load: "
                              f"{type(exc).__name__}: {exc}") from None
        instance = register_method(obj)
        if instance.name != ep.name:
            REGISTRY.pop(instance.name, None)
            raise ConfigError(f"entry point {ep.name} = {ep.value} ({ENTRY_POINT_GROUP}) registers a method named "
                              f"{instance.name!r}; the entry point's name must be the method's name")


def _from_path(spec: str) -> Method:
    module_name, _, attr = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise ConfigError(f"--method {spec}: module {module_name!r} not found ({exc}); is it on PYTHONPATH?") from None
    obj = module
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ConfigError(f"--method {spec}: {module_name} has no {attr!r}") from None
    return register_method(obj)


def get_method(name: str) -> Method:
    """The registered method ``name``, or the class at ``package.module:Class`` (imported and registered).

    Raises:
        ConfigError: unknown name (listing the available ones), or a plugin that cannot be loaded.
    """
    if not isinstance(name, str) or not name:
        raise ConfigError(f"method must be a name or package.module:Class, got {name!r}")
    if ":" in name:
        return _from_path(name)
    if name not in REGISTRY:
        _load_plugins()
    if name not in REGISTRY:
        raise ConfigError(f"unknown method {name!r}; available: {', '.join(available_methods())} "
                          "(or package.module:Class for a method outside vobench)")
    return REGISTRY[name]


def available_methods() -> list[str]:
    """Names of every registered method, built-ins first (in benchmark order), then plugins."""
    _load_plugins()
    return list(REGISTRY)


def _register_builtins() -> None:
    from vobench.builtin_methods import BUILTIN_METHODS

    for cls in BUILTIN_METHODS:
        register_method(cls)


_register_builtins()
