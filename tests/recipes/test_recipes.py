import json
from pathlib import Path

import pytest

from core.config import load_recipe, to_dict
from core.io.weights import WEIGHTS_DIR, load_card, sha256_file
from core.models import create_model, list_models

RECIPES = sorted(WEIGHTS_DIR.glob("*.toml"))
SHIPPED = sorted(WEIGHTS_DIR.glob("*.safetensors"))
EXPECTED = {"local_rf13", "local_rf21", "local_rf29", "local_rf35", "local_rf51", "railmask"}
EXPECTED |= {"local_rf21_rf51"}
EXPECTED |= {
    f"{kind}_{loss}" for kind in ("ae", "patchdiff") for loss in ("mse", "ssim", "gan", "gan_hist")
}


def test_the_expected_recipes_exist():
    assert EXPECTED <= {p.stem for p in RECIPES}


@pytest.mark.parametrize("path", RECIPES, ids=lambda p: p.stem)
def test_recipe_parses_strictly_and_names_a_model(path: Path):
    recipe = load_recipe(path)
    assert recipe.recipe.name == path.stem
    if recipe.recipe.kind == "ensemble":
        # Members are shipped PatchClass recipes, named by their path from the repository root.
        members = [load_recipe(member) for member in recipe.ensemble.members]
        assert all(m.recipe.kind == "patchclass" for m in members)
        assert all(Path(m).parent == Path("weights_recipes") for m in recipe.ensemble.members)
        return
    assert recipe.model.name in list_models()
    model = create_model(recipe.model.name, **recipe.model.overrides)
    # Stored bytes: float32 (local nets, < 2 MB) or float16 (auto-encoders, < 8 MB each).
    bytes_per_value = 2 if recipe.recipe.kind == "autoencoder" else 4
    limit = 8_000_000 if recipe.recipe.kind == "autoencoder" else 2_000_000
    assert sum(p.numel() for p in model.parameters()) * bytes_per_value < limit


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_weights_have_card_recipe_and_current_config(path: Path):
    card = load_card(path)
    recipe_path = path.with_suffix(".toml")
    assert recipe_path.is_file(), f"{path.name} has no recipe"
    assert card["sha256"] == sha256_file(path)
    limits = {"autoencoder": 8_000_000, "ensemble": 4_000_000}  # an ensemble: two local nets
    assert path.stat().st_size < limits.get(card["model"], 2_000_000)
    resolved_now = to_dict(load_recipe(recipe_path, card.get("overrides", [])))
    assert json.loads(json.dumps(resolved_now)) == card["resolved_config"], (
        "the recipe's defaults changed since these weights were trained; retrain or update"
    )


def test_everything_shipped_stays_under_40_mb():
    # The budget for the whole shipped set (weights, cards, recipes).
    assert sum(p.stat().st_size for p in WEIGHTS_DIR.iterdir() if p.is_file()) < 40_000_000


@pytest.mark.parametrize("name", ["local_rf21_rf51"])
def test_a_shipped_ensemble_holds_its_members_tensors_unchanged(name: str):
    import torch

    from core.io.weights import load_weights

    loaded = load_weights(name)
    assert loaded.card["model"] == "ensemble"
    for member, entry in zip(loaded.model.members, loaded.card["members"], strict=True):
        assert sha256_file(entry["weights"]) == entry["sha256"]  # the member as shipped now
        alone = load_weights(entry["weights"]).model.state_dict()
        assert all(torch.equal(v, member.state_dict()[k]) for k, v in alone.items())


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_recipe_states_its_time_and_tolerance(path: Path):
    text = path.with_suffix(".toml").read_text(encoding="utf-8")
    if load_recipe(path.with_suffix(".toml")).recipe.kind in ("autoencoder", "patchdiff"):
        assert "Tolerance:" in text and "min on 2 cores" in text


def _without(config: dict, *paths: str) -> dict:
    """`config` less the dotted keys in `paths` (what a K_p variant may change)."""
    out = json.loads(json.dumps(config))
    for path in paths:
        *parents, leaf = path.split(".")
        node = out
        for key in parents:
            node = node[key]
        node.pop(leaf)
    return out


@pytest.mark.parametrize(
    ("base", "variants", "may_differ"),
    [
        (
            "local_rf21",
            [f"local_rf{k}" for k in (13, 29, 35, 51)],
            # [eval] too: every K_p's card default (K, θ) is chosen under the battery alike
            # (twentieth to twenty-third sessions), so the Teach page compares like with like.
            ("recipe.name", "recipe.description", "model.name"),
        ),
        (
            "patchdiff_gan_hist",
            [f"patchdiff_gan_hist_rf{k}" for k in (13, 29, 35, 51)],
            ("recipe.name", "recipe.description", "model.name", "reconstruction.init_local"),
        ),
    ],
)
def test_the_k_p_ablation_differs_in_the_network_alone(base, variants, may_differ):
    # Table II and the Teach page compare receptive fields: everything else must be equal.
    reference = _without(to_dict(load_recipe(WEIGHTS_DIR / f"{base}.toml")), *may_differ)
    for name in variants:
        recipe = load_recipe(WEIGHTS_DIR / f"{name}.toml")
        assert _without(to_dict(recipe), *may_differ) == reference, name
        k_p = create_model(recipe.model.name).receptive_field
        assert name.endswith(f"rf{k_p}")
