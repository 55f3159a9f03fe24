"""Methods and learners as plugins: one loading path for the built-ins and everyone else's.

A package adds a method by an entry point in the ``dio_bench.methods`` group (a
:class:`~dio_bench.methods.Method` subclass or instance, named as the entry point) and a
learner by one in ``dio_bench.algorithms`` (an :class:`~dio_bench.algorithms.Algorithm`).
dio-bench's own register the same way (its ``pyproject.toml``); where the package metadata is
not there (a source tree run without installing), the built-ins are registered directly.

Each entry knows where it comes from (:class:`Source`), which ``dio-bench list`` shows. A
plugin's package, version and the hash of the files it declares as shaping its numbers enter
the id of every trial that uses it (:func:`identity`); the built-ins' do not (their
behaviour is guarded by versions and fingerprints).
"""

from __future__ import annotations

import hashlib
import inspect
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Generic, Iterable, TypeVar

from dio_bench.errors import DioError

#: the distribution whose entries are the built-ins
BUILTIN = "dio-bench"


@dataclass(frozen=True)
class Source:
    """The distribution that registers an entry, and its version."""

    package: str
    version: str

    @property
    def builtin(self) -> bool:
        return self.package == BUILTIN

    def __str__(self) -> str:
        return f"{self.package} {self.version}"


def load(group: str, kind: type, builtins: Iterable[Any]) -> dict[str, tuple[Any, Source]]:
    """Every entry of ``group`` (instances of ``kind``, by name) with its source; a plugin
    that cannot be loaded, or is not a ``kind`` named as its entry point, is a one-line
    error naming it."""
    from dio_bench import __version__

    # the built-ins first, in their order (a source tree without install metadata has only
    # these); dio-bench's own entry points then load them as any plugin is loaded
    found: dict[str, tuple[Any, Source]] = {obj.name: (obj, Source(BUILTIN, __version__))
                                            for obj in builtins}
    for ep in metadata.entry_points(group=group):
        dist = getattr(ep, "dist", None)
        source = Source(dist.metadata["Name"] if dist else "unknown",
                        dist.version if dist else "unknown")
        try:
            obj = ep.load()
            obj = obj() if isinstance(obj, type) else obj
        except Exception as err:  # noqa: BLE001 - someone else's code: one line
            raise DioError(f"the {group} plugin {ep.name!r} ({source}) cannot be loaded: "
                           f"{type(err).__name__}: {err}") from None
        if not isinstance(obj, kind) or getattr(obj, "name", None) != ep.name:
            raise DioError(f"the {group} plugin {ep.name!r} ({source}) is not a "
                           f"{kind.__name__} named {ep.name!r}")
        if ep.name in found and found[ep.name][1] != source:  # a plugin takes another's name
            raise DioError(f"{group}: {ep.name!r} is registered by {found[ep.name][1].package} "
                           f"and by {source}")
        found[ep.name] = (obj, source)
    return found


T = TypeVar("T")


class Registry(Generic[T]):
    """The entries of one entry-point group (``kind``: what each must be), loaded on first
    use; ``builtins`` makes dio-bench's own (the same objects its entry points name)."""

    def __init__(self, group: str, kind: type, builtins: Callable[[], Iterable[T]],
                 what: str):
        self.group, self.kind, self.builtins, self.what = group, kind, builtins, what
        self._loaded: dict[str, tuple[T, Source]] | None = None

    def _entries(self) -> dict[str, tuple[T, Source]]:
        if self._loaded is None:
            self._loaded = load(self.group, self.kind, self.builtins())
        return self._loaded

    def reset(self) -> None:
        """Load again on next use (after installing or faking a plugin)."""
        self._loaded = None

    def all(self) -> dict[str, T]:
        """Every entry by name: the built-ins and the installed plugins'."""
        return {name: obj for name, (obj, _) in self._entries().items()}

    def get(self, name: str) -> T:
        entries = self.all()
        if name not in entries:
            raise DioError(f"unknown {self.what} {name!r} (choose from {', '.join(entries)})")
        return entries[name]

    def source(self, name: str) -> Source:
        """Where an entry comes from."""
        self.get(name)
        return self._entries()[name][1]


def shaping_hash(obj: Any) -> str:
    """The sha256 of the files a plugin declares as shaping its numbers (its ``shapes``:
    paths, relative to its module's folder: a learner's, its class's module), by default its
    class's source file."""
    # an entry that is data (a learner's Algorithm) names the module of its code itself
    where = getattr(obj, "source_file", None)
    module_file = Path(where() if where else inspect.getsourcefile(type(obj)) or "")
    declared = getattr(obj, "shapes", None) or (module_file.name,)
    h = hashlib.sha256()
    for name in sorted(declared):
        path = module_file.parent / name
        try:
            h.update(name.encode() + b"\0" + path.read_bytes())
        except OSError:
            raise DioError(f"plugin {getattr(obj, 'name', obj)!r} declares {name} as shaping "
                           f"its numbers, and there is no {path}") from None
    return h.hexdigest()


def identity(obj: Any, source: Source) -> dict[str, str] | None:
    """What of a plugin enters a trial's identity: None for a built-in."""
    if source.builtin:
        return None
    return {"package": source.package, "version": source.version, "shapes": shaping_hash(obj)}


def first_line(obj: Any) -> str:
    """The first line of an entry's docstring (what ``dio-bench list`` prints)."""
    doc = (type(obj).__doc__ or "").strip()
    return doc.splitlines()[0] if doc else ""
