"""Placeholder of the settings API (replaced by the one configuration source)."""

from dataclasses import dataclass, field


@dataclass(frozen=True)
class SettingSpec:
    """Description, unit and range of one setting."""

    description: str
    unit: str = ''
    min: float | None = None
    max: float | None = None
    choices: tuple | None = None
    runtime: bool = True


def setting(default, description, *, unit='', min=None, max=None, choices=None,
            runtime=True):
    """A dataclass field carrying its :class:`SettingSpec`."""
    meta = {'setting': SettingSpec(description, unit, min, max,
                                   tuple(choices) if choices is not None else None, runtime)}
    if isinstance(default, (list, tuple)):
        value = tuple(default)
        return field(default=value, metadata=meta)
    return field(default=default, metadata=meta)


def check_settings(instance) -> None:
    """Validate a config instance (placeholder)."""
