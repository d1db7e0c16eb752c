"""A mean ensemble of per-pixel two-class networks (PatchClass of several K_p).

The ensemble's class probabilities are the mean of its members' softmax outputs, p = (1/M) Σ_m
softmax(f_m(x)), the "deep ensemble" of Lakshminarayanan, Pritzel and Blundell (NeurIPS 2017).
It returns log p as its logits, so softmax of its output is p exactly (p sums to 1 over the two
classes) and every detector call that takes the softmax of a PatchClass output takes an ensemble
unchanged. Networks with different receptive fields err in different places: on the held-out
world style, `local_rf21` and `local_rf51` adapted to one line reach a higher F1 averaged than
either alone (docs/BENCHMARKS.md, seventeenth session).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from core.models.registry import create_model, register_model

# log(0) would give -inf logits; the smallest normal float32 keeps them finite.
_TINY = torch.finfo(torch.float32).tiny


@dataclass(frozen=True, slots=True)
class EnsembleConfig:
    """Which networks are averaged.

    Attributes:
        members: registry names of the member networks, in order (state-dict keys
            ``members.0.*``, ``members.1.*``, ...); at least two.
        member_configs: each member's config overrides (its card's ``model_config``), one per
            member; empty = every member at its defaults.
    """

    members: tuple[str, ...] = ("patchclass_k21", "patchclass_k51")
    member_configs: tuple[dict[str, Any], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        # JSON cards give lists; the config stays a frozen value either way.
        object.__setattr__(self, "members", tuple(str(m) for m in self.members))
        object.__setattr__(self, "member_configs", tuple(dict(c) for c in self.member_configs))
        if len(self.members) < 2:
            raise ValueError(f"an ensemble needs at least two members, got {list(self.members)}")
        if "ensemble" in self.members:
            raise ValueError("an ensemble cannot be a member of an ensemble")
        if self.member_configs and len(self.member_configs) != len(self.members):
            raise ValueError(
                f"member_configs has {len(self.member_configs)} entries for "
                f"{len(self.members)} members"
            )


class MeanEnsemble(nn.Module):
    """Average the class probabilities of member networks.

    Shapes:
        x: (B, C, H, W), what every member takes (ImageNet-normalised RGB for PatchClass).
        returns: (B, 2, H, W) float32 log-probabilities, used as logits; channel 0 = "not
            railway", as for each member.
    """

    def __init__(self, config: EnsembleConfig) -> None:
        super().__init__()
        self.config = config
        overrides = config.member_configs or tuple({} for _ in config.members)
        self.members = nn.ModuleList(
            create_model(name, **dict(member))
            for name, member in zip(config.members, overrides, strict=True)
        )

    @property
    def receptive_field(self) -> int:
        """K_p of the widest member, px: an output pixel depends on that much of the input."""
        return max(int(getattr(m, "receptive_field", 0)) for m in self.members)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        probabilities = torch.stack([torch.softmax(m(x).float(), dim=1) for m in self.members])
        return probabilities.mean(dim=0).clamp_min(_TINY).log()


@register_model("ensemble")
def ensemble(**overrides) -> MeanEnsemble:
    return MeanEnsemble(EnsembleConfig(**overrides))


def ensemble_of(models: list[nn.Module]) -> MeanEnsemble:
    """An ensemble holding copies of already built (e.g. trained) member networks' tensors.

    Raises:
        ValueError: fewer than two models, or a model the registry did not build.
    """
    from core.models.registry import model_config

    names = [getattr(m, "model_name", "") for m in models]
    if not all(names):
        raise ValueError("ensemble members must be registry models (create_model)")
    model = create_model(
        "ensemble", members=names, member_configs=[model_config(m) for m in models]
    )
    for target, source in zip(model.members, models, strict=True):
        target.load_state_dict(source.state_dict(), strict=True)
    return model
