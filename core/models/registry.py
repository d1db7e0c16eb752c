"""A timm-style model registry: names -> three-line factories.

Every factory takes keyword overrides of its model's frozen config dataclass, so a weights
card's ``model_config`` rebuilds the exact network:
``create_model(card["model"], **card["model_config"])``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from torch import nn

_FACTORIES: dict[str, Callable[..., nn.Module]] = {}
_FAMILIES: dict[str, str] = {}


def register_model(
    name: str, family: str | None = None
) -> Callable[[Callable[..., nn.Module]], Callable[..., nn.Module]]:
    """Register a factory under `name`; the family defaults to the text before the first "_".

    Raises:
        ValueError: `name` is already registered.
    """

    def decorator(factory: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if name in _FACTORIES:
            raise ValueError(f"model {name!r} is registered twice")
        _FACTORIES[name] = factory
        _FAMILIES[name] = family or name.split("_")[0]
        return factory

    return decorator


def list_models(family: str | None = None) -> list[str]:
    """Registered model names, sorted; only those of `family` (e.g. "patchclass") when given."""
    return sorted(n for n in _FACTORIES if family is None or _FAMILIES[n] == family)


def create_model(name: str, **overrides: Any) -> nn.Module:
    """Build a registered model with its default config updated by `overrides`.

    The model gets a ``model_name`` attribute so that weights files can record what built it.

    Raises:
        KeyError: `name` is not registered (the message lists the valid names).
        ValueError: an override is not a field of the model's config, or has a bad value.
    """
    if name not in _FACTORIES:
        raise KeyError(f"unknown model {name!r}; valid names: {', '.join(list_models())}")
    try:
        model = _FACTORIES[name](**overrides)
    except TypeError as err:
        # dataclasses.replace reports an unknown field as a TypeError; it is the caller's input.
        raise ValueError(f"model {name!r}: bad override ({err})") from err
    model.model_name = name
    return model


def model_config(model: nn.Module) -> dict[str, Any]:
    """The model's config as a JSON-ready dict (what `create_model` needs to rebuild it)."""
    config = getattr(model, "config", None)
    if config is None or not dataclasses.is_dataclass(config):
        raise ValueError(f"{type(model).__name__} has no dataclass `config`; cannot describe it")
    return dataclasses.asdict(config)
