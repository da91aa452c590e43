"""How settings are declared: frozen groups of one concern each, bundled into a run's settings.

A group is a frozen dataclass whose fields, declared with :func:`setting`, hold their help
text and choices (the command line's flags come from them) and are validated once in its
``__post_init__``. A :class:`Bundle` holds one group per concern and reads, is built, changed
and written to ``config.json`` as one flat namespace of setting names.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Iterator
from typing import Any, ClassVar

from mbeann_jax.evaluation.spec import MISSING, setting  # noqa: F401  (setting: re-exported)


def setting_fields(group: type) -> list[dataclasses.Field]:
    """The fields of a group that are user settings (declared with help text).

    Args:
        group: a settings dataclass.

    Returns:
        Its fields with ``help`` metadata, in declaration order.
    """
    return [f for f in dataclasses.fields(group) if "help" in f.metadata]


# ---------------------------------------------------------------------- validation helpers


def check_int(name: str, value: Any, minimum: int, optional: bool = False) -> None:
    """Raise ``ValueError`` unless ``value`` is an integer >= ``minimum`` (or None if optional)."""
    if optional and value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def check_probability(name: str, value: Any) -> None:
    """Raise ``ValueError`` unless ``value`` is a number in [0, 1]."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")


def check_number(name: str, value: Any, *, positive: bool) -> None:
    """Raise ``ValueError`` unless ``value`` is a finite number > 0 (``positive``) or >= 0."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or not (value > 0 if positive else value >= 0):
        raise ValueError(
            f"{name} must be {'>' if positive else '>='} 0 (a finite number), got {value!r}"
        )


def check_bool(name: str, value: Any) -> None:
    """Raise ``ValueError`` unless ``value`` is True or False."""
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be True or False, got {value!r}")


def check_choice(name: str, value: Any, choices: tuple) -> None:
    """Raise ``ValueError`` unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ValueError(
            f"{name} must be one of {', '.join(repr(c) for c in choices)}, got {value!r}"
        )


# ---------------------------------------------------------------------- bundles


class Bundle:
    """Base of a run's settings: one frozen group per concern, read and built by setting name.

    Subclasses are frozen dataclasses (``init=False``) whose fields are the groups (at least
    ``search``, with a ``normalize`` setting, and ``evaluation``, a ``TaskSettings``); they list in
    ``NESTED`` the groups that hold a group of their own (``{"search": ("mutation",)}``: the
    mutation rules inside the algorithm settings) and in ``REQUIRED`` the settings without a
    default.
    """

    NESTED: ClassVar[dict[str, tuple[str, ...]]] = {}
    REQUIRED: ClassVar[tuple[str, ...]] = ()
    KIND: ClassVar[str] = "config"

    def __init__(self, *required: Any, **settings: Any) -> None:
        if required:  # positional: the settings without a default, in REQUIRED's order
            if len(required) > len(self.REQUIRED):
                raise TypeError(
                    f"{type(self).__name__} takes at most {len(self.REQUIRED)} positional "
                    f"settings ({', '.join(self.REQUIRED)}), got {len(required)}"
                )
            given = dict(zip(self.REQUIRED, required, strict=False))
            twice = sorted(set(given) & set(settings))
            if twice:
                raise TypeError(f"setting(s) given twice: {', '.join(twice)}")
            settings = {**given, **settings}
        groups = {f.name for f in dataclasses.fields(self)}  # type: ignore[arg-type]
        if settings and set(settings) <= groups and len(settings) == len(groups):
            parts = settings  # built from its groups
        else:
            parts = self._groups_from_settings(settings)
        for name, value in parts.items():
            object.__setattr__(self, name, value)
        self.__post_init__()

    def __post_init__(self) -> None:
        """Checks across groups (each group has checked its own settings)."""

    def env_kwargs(self) -> dict[str, Any]:
        """Keyword options for ``envs.make``: solver settings that are set, plus env_options.

        Returns:
            The options dict.
        """
        return self.evaluation.env_kwargs()  # type: ignore[attr-defined]

    def eval_spec(self, **changes: Any) -> Any:
        """The evaluation spec of these settings: the task, environment, backend and hardware.

        The input clip is ``obs_clip`` when the algorithm normalizes its inputs, none without.

        Args:
            **changes: spec fields to change (e.g. ``backend="mjx"``).

        Returns:
            The :class:`~mbeann_jax.evaluation.spec.EvalSpec`.
        """
        search, evaluation = self.search, self.evaluation  # type: ignore[attr-defined]
        return evaluation.eval_spec(search.normalize, **changes)

    def validate(self) -> None:
        """Check every setting again (each group checks its own when it is made).

        Raises:
            ValueError: naming the first invalid setting and why.
        """
        type(self)(**self.settings())

    # -------------------------------------------------------------- the flat namespace

    @classmethod
    def _layout(cls) -> list[tuple[str, str | None, dataclasses.Field]]:
        """``(group, nested group or None, field)`` of every setting, in declaration order."""
        cached = cls.__dict__.get("_LAYOUT_CACHE")
        if cached is None:
            cached = list(cls._walk())
            cls._LAYOUT_CACHE = cached  # type: ignore[attr-defined]
            cls._INDEX_CACHE = {f.name: (g, n) for g, n, f in cached}  # type: ignore[attr-defined]
        return cached

    @classmethod
    def _walk(cls) -> Iterator[tuple[str, str | None, dataclasses.Field]]:
        hints = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        for gname, gfield in hints.items():
            gtype = _resolve(gfield.type, cls)
            for f in setting_fields(gtype):
                yield gname, None, f
            for nested in cls.NESTED.get(gname, ()):
                ntype = _resolve(
                    next(x for x in dataclasses.fields(gtype) if x.name == nested).type, gtype
                )
                for f in setting_fields(ntype):
                    yield gname, nested, f

    @classmethod
    def setting_names(cls) -> list[str]:
        """Every setting's name, in declaration order.

        Returns:
            The names (what ``config.json`` holds and the constructor takes).
        """
        return [f.name for _, _, f in cls._layout()]

    @classmethod
    def _groups_from_settings(cls, settings: dict[str, Any]) -> dict[str, Any]:
        layout = list(cls._layout())
        names = {f.name for _, _, f in layout}
        unknown = sorted(set(settings) - names)
        if unknown:
            raise ValueError(f"unknown {cls.KIND} setting(s): {', '.join(unknown)}")
        missing = [n for n in cls.REQUIRED if n not in settings]
        if missing:
            raise ValueError(f"{cls.KIND} lacks the setting(s): {', '.join(missing)}")
        per_group: dict[str, dict[str, Any]] = {}
        per_nested: dict[tuple[str, str], dict[str, Any]] = {}
        for gname, nested, f in layout:
            if f.name in settings:
                if nested is None:
                    per_group.setdefault(gname, {})[f.name] = settings[f.name]
                else:
                    per_nested.setdefault((gname, nested), {})[f.name] = settings[f.name]
        parts = {}
        for gfield in dataclasses.fields(cls):  # type: ignore[arg-type]
            gtype = _resolve(gfield.type, cls)
            kwargs = per_group.get(gfield.name, {})
            for nested in cls.NESTED.get(gfield.name, ()):
                ntype = _resolve(
                    next(x for x in dataclasses.fields(gtype) if x.name == nested).type, gtype
                )
                kwargs[nested] = ntype(**per_nested.get((gfield.name, nested), {}))
            parts[gfield.name] = gtype(**kwargs)
        return parts

    def __getattr__(self, name: str) -> Any:
        # Only called when normal lookup fails: a setting name resolves to its group's value.
        if name.startswith("_") or name in type(self).__dataclass_fields__:  # type: ignore[attr-defined]
            raise AttributeError(name)
        cls = type(self)
        cls._layout()
        where = cls.__dict__["_INDEX_CACHE"].get(name)
        if where is not None:
            group = object.__getattribute__(self, where[0])
            return getattr(group if where[1] is None else getattr(group, where[1]), name)
        raise AttributeError(f"{type(self).__name__} has no setting {name!r}")

    def settings(self) -> dict[str, Any]:
        """Every setting by name.

        Returns:
            ``{name: value}`` in declaration order.
        """
        return {name: getattr(self, name) for name in self.setting_names()}

    def resolved(self) -> Any:
        """These settings with the physics setting ``"auto"`` resolved for this process.

        Every run resolves its settings once when it starts (and records them), so resume and
        the run's files name the physics it ran with (``TaskSettings.resolved``).

        Returns:
            The settings (``self`` when nothing is left to resolve).
        """
        evaluation = self.evaluation  # type: ignore[attr-defined]
        if evaluation.spec.physics != "auto":
            return self
        return self.replace(physics=evaluation.resolved().spec.physics)

    def replace(self, **changes: Any) -> Any:
        """A validated copy with some settings changed.

        Args:
            **changes: setting names and new values.

        Returns:
            The new settings.
        """
        unknown = sorted(set(changes) - set(self.setting_names()))
        if unknown:
            raise ValueError(f"unknown {self.KIND} setting(s): {', '.join(unknown)}")
        return type(self)(**{**self.settings(), **changes})

    # -------------------------------------------------------------- JSON

    def to_json(self) -> dict[str, Any]:
        """Every setting as one flat JSON-serialisable object (``config.json``).

        Returns:
            ``{name: value}``.
        """
        settings = self.settings()
        first = {k: settings.pop(k) for k in self.REQUIRED}  # the identity first, for a reader
        return {k: _jsonable(v) for k, v in {**first, **settings}.items()}

    @classmethod
    def from_json(cls, data: Any) -> Any:
        """Rebuild from :meth:`to_json` output (missing settings take their defaults).

        Args:
            data: the object.

        Returns:
            The validated settings.

        Raises:
            ValueError: for a non-object, an unknown or missing setting, or an invalid value.
        """
        if not isinstance(data, dict):
            raise ValueError(f"{cls.KIND} JSON must be an object, got {type(data).__name__}")
        absent = {
            f.name: f.metadata["absent"]
            for _, _, f in cls._layout()  # type: ignore[attr-defined]
            if f.metadata.get("absent", MISSING) is not MISSING and f.name not in data
        }
        data = {k: _from_jsonable(cls, k, v) for k, v in data.items()}
        if "physics" not in data and data.get("backend") == "mjx":
            # Written before the physics setting: MJX's JAX physics with the solver default of
            # that time, which an unset solver_iterations keeps meaning.
            if data.get("solver_iterations") is None:
                data["solver_iterations"] = LEGACY_MJX_SOLVER_ITERATIONS
        return cls(**{**absent, **data})

    @classmethod
    def free_on_resume(cls) -> list[str]:
        """The settings a resumed run may change (declared ``setting(..., free_on_resume=True)``:
        evaluation hardware and chunking, checkpoint cadence; results never depend on them).

        Returns:
            Their names, in declaration order.
        """
        return [f.name for _, _, f in cls._layout() if f.metadata.get("free_on_resume")]

    @classmethod
    def normalized_json(cls, saved: Any, current: dict[str, Any] | None = None) -> Any:
        """A stored settings record as this release writes it, for comparing with :meth:`to_json`.

        A ``config.json`` or checkpoint written before a setting existed lacks it; read back,
        the setting takes its default, which is what the release that wrote it did. The
        settings that results never depend on (:meth:`free_on_resume`: hardware, chunking,
        checkpoint cadence) take ``current``'s values, so a resumed run may change them. A
        record that does not parse is returned as it is (and so differs).

        Args:
            saved: the stored record.
            current: the requested settings (a :meth:`to_json`), if any.

        Returns:
            The normalised record.
        """
        try:
            record = cls.from_json(saved).to_json()
        except (ValueError, TypeError):
            return saved
        for name in cls.free_on_resume():
            if current is not None and name in current and name in record:
                record[name] = current[name]
        return record


LEGACY_MJX_SOLVER_ITERATIONS = 4
"""The MJX physics' default Newton iterations of the releases before the ``physics`` setting."""


def _resolve(annotation: Any, owner: type) -> type:
    """The class a (possibly string) field annotation names, looked up in the owner's module."""
    if isinstance(annotation, type):
        return annotation
    module = sys.modules[owner.__module__]
    return getattr(module, str(annotation))


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    return value


def _from_jsonable(cls: type, name: str, value: Any) -> Any:
    """JSON lists back to tuples where the setting's default is a tuple."""
    if isinstance(value, list):
        for _, _, f in cls._layout():  # type: ignore[attr-defined]
            if f.name == name and isinstance(f.default, tuple):
                return tuple(value)
    return value
