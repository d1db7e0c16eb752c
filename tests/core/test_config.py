import pytest

from core.config import (
    LocalEvalConfig,
    PatchClassRecipe,
    RailMaskRecipe,
    TrainConfig,
    apply_overrides,
    from_dict,
    load_recipe,
    parse_recipe,
    to_dict,
)

MINIMAL = {"recipe": {"name": "x", "kind": "patchclass"}, "model": {"name": "patchclass_k21"}}


def test_defaults_fill_the_resolved_config():
    recipe = parse_recipe(MINIMAL)
    assert isinstance(recipe, PatchClassRecipe)
    resolved = to_dict(recipe)
    assert resolved["train"]["lr"] == 0.1 and resolved["train"]["milestones"] == [0.5, 0.75, 0.9]
    assert from_dict(PatchClassRecipe, resolved) == recipe


def test_kind_selects_the_schema():
    recipe = parse_recipe(
        {"recipe": {"name": "m", "kind": "railmask"}, "model": {"name": "railmask_unet"}}
    )
    assert isinstance(recipe, RailMaskRecipe)
    with pytest.raises(ValueError, match="recipe.kind"):
        parse_recipe({"recipe": {"name": "m", "kind": "gan"}, "model": {"name": "x"}})


def test_unknown_keys_name_the_valid_ones():
    with pytest.raises(
        ValueError, match=r"unknown key train.lrate; valid keys in \[train\]: steps"
    ):
        parse_recipe({**MINIMAL, "train": {"lrate": 0.1}})
    with pytest.raises(ValueError, match="unknown key trian"):
        parse_recipe({**MINIMAL, "trian": {}})


def test_wrong_types_are_errors():
    with pytest.raises(ValueError, match="train.steps: expected an integer"):
        parse_recipe({**MINIMAL, "train": {"steps": 1.5}})
    with pytest.raises(ValueError, match="steps: expected an integer"):
        from_dict(TrainConfig, {"steps": True})
    with pytest.raises(ValueError, match="is not one of"):
        from_dict(TrainConfig, {"optimizer": "lbfgs"})
    with pytest.raises(ValueError, match="expected a string"):
        parse_recipe({**MINIMAL, "recipe": {"name": 3, "kind": "patchclass"}})


def test_missing_required_key():
    with pytest.raises(ValueError, match="missing required key"):
        parse_recipe({"recipe": {"name": "x", "kind": "patchclass"}})


def test_dotted_overrides_take_the_field_type():
    recipe = parse_recipe(
        MINIMAL,
        [
            "train.lr=0.05",
            "train.steps=7",
            "train.milestones=[0.2, 0.4]",
            "recipe.description=two words",
            "model.overrides.stages=2",
            "train.lr=1",  # an int for a float field
        ],
    )
    assert recipe.train.lr == 1.0 and isinstance(recipe.train.lr, float)
    assert recipe.train.steps == 7 and recipe.train.milestones == (0.2, 0.4)
    assert recipe.recipe.description == "two words"
    assert recipe.model.overrides == {"stages": 2}


def test_bad_overrides():
    with pytest.raises(ValueError, match="unknown key 'lrr' in train"):
        parse_recipe(MINIMAL, ["train.lrr=1"])
    with pytest.raises(ValueError, match="section.key=value"):
        parse_recipe(MINIMAL, ["train.lr"])
    with pytest.raises(ValueError, match="expected a number"):
        parse_recipe(MINIMAL, ["train.lr=fast"])


def test_overrides_do_not_modify_the_input():
    data = {"recipe": {"name": "x", "kind": "patchclass"}, "model": {"name": "m"}}
    apply_overrides(PatchClassRecipe, data, ["train.steps=3"])
    assert "train" not in data


def test_value_checks_in_post_init():
    with pytest.raises(ValueError, match="val_seed must differ"):
        parse_recipe({**MINIMAL, "data": {"crops_seed": 5, "val_seed": 5}})


def test_an_anchor_needs_weights_to_pull_toward():
    with pytest.raises(ValueError, match="init_weights"):
        parse_recipe({**MINIMAL, "train": {"anchor": 0.01}})
    with pytest.raises(ValueError, match=">= 0"):
        parse_recipe({**MINIMAL, "train": {"anchor": -0.1, "init_weights": "local_rf21"}})
    recipe = parse_recipe({**MINIMAL, "train": {"anchor": 0.01, "init_weights": "local_rf21"}})
    assert recipe.train.anchor == 0.01


def test_load_recipe_names_the_file(tmp_path):
    path = tmp_path / "r.toml"
    path.write_text(
        '[recipe]\nname = "x"\nkind = "patchclass"\n[model]\nname = "m"\n[train]\nfoo = 1\n'
    )
    with pytest.raises(ValueError, match="r.toml"):
        load_recipe(path)
    path.write_text("[recipe\n")
    with pytest.raises(ValueError, match="invalid TOML"):
        load_recipe(path)


def test_global_recipe_kinds_parse_with_their_sections():
    from core.config import AutoEncoderRecipe, PatchDiffRecipe, parse_recipe

    ae = parse_recipe(
        {
            "recipe": {"name": "ae", "kind": "autoencoder"},
            "model": {"name": "autoencoder"},
            "loss": {"mse": 1.0, "gan": 0.1},
        }
    )
    assert isinstance(ae, AutoEncoderRecipe)
    assert ae.loss.real_label == 0.9 and ae.loss.conditional and ae.sampling.sub_crop == 128
    diff = parse_recipe(
        {
            "recipe": {"name": "pd", "kind": "patchdiff"},
            "model": {"name": "patchclass_k21", "overrides": {"in_channels": 6}},
            "reconstruction": {"autoencoder": "ae_gan_hist"},
        },
        ["reconstruction.objects=10"],
    )
    assert isinstance(diff, PatchDiffRecipe) and diff.reconstruction.objects == 10


def test_global_recipe_values_are_checked():
    from core.config import parse_recipe

    base = {"recipe": {"name": "ae", "kind": "autoencoder"}, "model": {"name": "autoencoder"}}
    with pytest.raises(ValueError, match="at least one"):
        parse_recipe({**base, "loss": {}})
    with pytest.raises(ValueError, match="real_label"):
        parse_recipe({**base, "loss": {"gan": 1.0, "real_label": 1.5}})
    with pytest.raises(ValueError, match="multiple of 32"):
        parse_recipe({**base, "loss": {"mse": 1.0}, "sampling": {"sub_crop": 100}})
    with pytest.raises(ValueError, match="missing required key"):
        parse_recipe(base)  # an auto-encoder recipe must say which losses it trains with


def test_ensemble_recipes_name_at_least_two_member_recipes():
    from core.config import EnsembleRecipe

    base = {"recipe": {"name": "e", "kind": "ensemble"}}
    recipe = parse_recipe({**base, "ensemble": {"members": ["a.toml", "b.toml"]}})
    assert isinstance(recipe, EnsembleRecipe)
    assert recipe.ensemble.members == ("a.toml", "b.toml") and recipe.eval.kernels[0] == 7
    with pytest.raises(ValueError, match="at least two"):
        parse_recipe({**base, "ensemble": {"members": ["a.toml"]}})
    with pytest.raises(ValueError, match="missing required key"):
        parse_recipe(base)


def test_eval_pick_is_checked():
    with pytest.raises(ValueError, match="eval.pick must be one of"):
        LocalEvalConfig(pick="argmax")
    assert LocalEvalConfig(pick="robust").pick_corruptions == ()  # the whole battery
    with pytest.raises(ValueError, match="unknown corruption"):
        LocalEvalConfig(pick="robust", pick_corruptions=("sepia",))
    with pytest.raises(ValueError, match="pick_limit"):
        LocalEvalConfig(pick_limit=-1)
