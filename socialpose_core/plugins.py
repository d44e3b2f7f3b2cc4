"""The plugin manager: loads each ``socialpose`` entry point on its own and keeps what registered.

A plugin that fails to import or to register is recorded with its error (``socialpose plugins``
shows it) and the others keep working. ``SOCIALPOSE_DISABLE_PLUGINS=a,b`` blocks entry points by
name.
"""

from __future__ import annotations

import os
import traceback
from importlib import metadata
from typing import Optional

import attrs
import pluggy

from socialpose_core import hookspecs

ENTRY_POINT_GROUP = "socialpose"


class PluginError(ValueError):
    """A user-facing plugin problem (unknown backbone, no adapter, ...)."""


@attrs.define
class PluginInfo:
    name: str
    distribution: str = ""
    version: str = ""
    backbones: list[str] = attrs.field(factory=list)
    datasets: list[str] = attrs.field(factory=list)
    metrics: list[str] = attrs.field(factory=list)
    commands: list[str] = attrs.field(factory=list)  # CLI commands its register_commands added
    hooks: list[str] = attrs.field(factory=list)
    error: Optional[str] = None
    traceback: str = ""


class Manager:
    """One pluggy PluginManager plus what the plugins registered through it."""

    def __init__(self, load_entry_points: bool = True):
        self.pm = pluggy.PluginManager("socialpose")
        self.pm.add_hookspecs(hookspecs)
        self.plugins: dict[str, PluginInfo] = {}
        self._backbones: dict[str, type] = {}
        self._datasets: dict[str, object] = {}
        self._metrics: dict[str, object] = {}
        # register_* hooks run on first use, so that loading the plugins imports no torch
        self._pending: list[tuple[object, PluginInfo]] = []
        if load_entry_points:
            self._load_entry_points()

    # -- loading -------------------------------------------------------------------------
    def _load_entry_points(self):
        disabled = {n.strip() for n in os.environ.get("SOCIALPOSE_DISABLE_PLUGINS", "").split(",") if n.strip()}
        for ep in sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
            if ep.name in disabled or ep.name in self.plugins:
                continue
            dist = getattr(ep, "dist", None)
            info = PluginInfo(
                name=ep.name,
                distribution=dist.metadata["Name"] if dist else "",
                version=dist.version if dist else "",
            )
            try:
                module = ep.load()
            except Exception as exc:  # a broken plugin must not take the others down
                info.error = _one_line(exc)
                info.traceback = traceback.format_exc()
                self.plugins[ep.name] = info
                continue
            self.register(module, name=ep.name, info=info)

    def register(self, plugin, name: Optional[str] = None, info: Optional[PluginInfo] = None) -> PluginInfo:
        """Register a plugin object or module (entry points and tests both come through here)."""
        name = name or getattr(plugin, "__name__", None) or repr(plugin)
        info = info or PluginInfo(name=name)
        self.plugins[name] = info
        try:
            self.pm.register(plugin, name=name)
        except Exception as exc:
            info.error = _one_line(exc)
            return info
        info.hooks = sorted(h.name for h in self.pm.get_hookcallers(plugin) or [])
        self._pending.append((plugin, info))
        return info

    def _collect_pending(self):
        while self._pending:
            plugin, info = self._pending.pop(0)
            self._collect(plugin, info)

    @property
    def backbones(self) -> dict[str, type]:
        self._collect_pending()
        return self._backbones

    @property
    def datasets(self) -> dict[str, object]:
        self._collect_pending()
        return self._datasets

    @property
    def metrics(self) -> dict[str, object]:
        self._collect_pending()
        return self._metrics

    def unregister(self, name: str):
        plugin = self.pm.get_plugin(name)
        if plugin is not None:
            self.pm.unregister(plugin)
        self._pending = [(p, i) for p, i in self._pending if i.name != name]
        info = self.plugins.pop(name, None)
        if info:
            for b in info.backbones:
                self._backbones.pop(b, None)
            for d in info.datasets:
                self._datasets.pop(d, None)
            for m in info.metrics:
                self._metrics.pop(m, None)

    def _collect(self, plugin, info: PluginInfo):
        """Run the plugin's register_* hooks and keep what it registers, in its own try/except."""
        def call(hook_name, register):
            impl = getattr(plugin, hook_name, None)
            if impl is None:
                return
            try:
                impl(register=register)
            except Exception as exc:
                info.error = f"{hook_name}: {_one_line(exc)}"

        def register_backbone(cls):
            name = getattr(cls, "name", None)
            if not name:
                raise PluginError(f"backbone {cls!r} has no name")
            if name in self._backbones and self._backbones[name] is not cls:
                raise PluginError(f"backbone {name!r} is already registered by another plugin")
            self._backbones[name] = cls
            info.backbones.append(name)

        def register_dataset(spec):
            if spec.name in self._datasets and self._datasets[spec.name] is not spec:
                raise PluginError(f"dataset {spec.name!r} is already registered by another plugin")
            self._datasets[spec.name] = spec
            info.datasets.append(spec.name)

        def register_metric(name, fn):
            if name in self._metrics and self._metrics[name] is not fn:
                raise PluginError(f"metric {name!r} is already registered by another plugin")
            self._metrics[name] = fn
            info.metrics.append(name)

        call("register_backbones", register_backbone)
        call("register_datasets", register_dataset)
        call("register_metrics", register_metric)

    # -- lookups -------------------------------------------------------------------------
    def backbone(self, name: str) -> type:
        """A backbone class by name, or by the name of a plugin that registers exactly one."""
        if name in self.backbones:
            return self.backbones[name]
        info = self.plugins.get(name)
        if info is not None and len(info.backbones) == 1:
            return self.backbones[info.backbones[0]]
        if info is not None and info.backbones:
            raise PluginError(f"plugin {name!r} registers several backbones ({', '.join(info.backbones)}); name one")
        broken = [p.name for p in self.plugins.values() if p.error]
        hint = f" (plugins that failed to load: {', '.join(broken)}; see `socialpose plugins`)" if broken else ""
        raise PluginError(f"unknown backbone {name!r}; known: {', '.join(sorted(self.backbones)) or 'none'}{hint}")

    def dataset(self, name: str):
        if name not in self.datasets:
            raise PluginError(f"unknown dataset {name!r}; known: {', '.join(sorted(self.datasets)) or 'none'}")
        return self.datasets[name]

    @property
    def hook(self):
        return self.pm.hook


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


_MANAGER: Optional[Manager] = None


def get_manager() -> Manager:
    """The process-wide manager, loaded from the entry points on first use."""
    global _MANAGER
    if _MANAGER is None:
        _MANAGER = Manager()
    return _MANAGER


def reset_manager():
    """Forget the loaded plugins (tests; after installing a plugin in-process)."""
    global _MANAGER
    _MANAGER = None
