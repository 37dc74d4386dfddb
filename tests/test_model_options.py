"""Each model's options are declared once, in the options dataclass beside its builder: every model YAML
only sets declared options, and a YAML that repeats a default does so on purpose (listed below)."""

from __future__ import annotations

from luseg.config import EXPERIMENTS, load_model_spec, load_yaml
from luseg.config_schema import model_keys, model_rules
from luseg.models.options import defaults_of
from luseg.models.registry import list_models, model_info, options_of

# Defaults a model YAML writes out again. Each one stays because the resolved config (and so every run
# id of every sweep) holds the key: removing it from the YAML would change the ids of finished runs.
# A YAML is also where a reader looks up the value the paper used, so these are documented here, not
# removed; a new repeat must be added here on purpose.
KEPT_FOR_RUN_IDS = {
    "clft": {"variant", "depth_input", "fx", "fy", "cx", "cy", "intrinsics_size", "depth_mean", "depth_std",
             "class_weights", "rgb_norm", "mode", "as_coded", "resample_dim", "img_size", "pretrained"},
    "inconseg": {"encoder_depth", "num_classes", "pretrained", "logits_bn_relu", "ignore_index"},
    "potcrackseg": {"backbone", "embed_dim", "pretrained", "drop_path_rate", "drop_path_quirk", "rgb_norm",
                    "aux_weight", "bn_eps", "bn_momentum"},
    "luseg_rgb": {"encoder_depth", "num_classes", "pretrained", "logits_bn_relu", "lovasz_classes",
                  "lovasz_per_image", "ignore_index"},
    "luseg_depth": {"encoder_depth", "num_classes", "pretrained", "logits_bn_relu", "lovasz_classes",
                    "lovasz_per_image", "ignore_index"},
    "luseg": {"encoder_depth", "num_classes", "pretrained", "logits_bn_relu", "contrast_source",
              "contrastive_weight", "temperature", "stage2_rgb_init", "teacher_checkpoint", "lovasz_classes",
              "lovasz_per_image", "ignore_index"},
}  # fmt: skip


def _same(a, b) -> bool:
    norm = lambda v: tuple(v) if isinstance(v, list | tuple) else v  # noqa: E731
    return norm(a) == norm(b)


def project_models() -> list[str]:
    """The project's registered models (other tests register tiny networks of their own)."""
    return [n for n in list_models() if model_info(n).module.split(".")[0] in ("luseg", "baselines")]


def test_every_registered_model_declares_its_options():
    assert {"luseg", "luseg_rgb", "inconseg", "potcrackseg", "clft"} <= set(project_models())
    for name in project_models():
        info = model_info(name)
        assert info.options is not None, f"{name}: register it with options=<its options dataclass>"
        assert model_keys(name) == {"model.name", *(f"model.{k}" for k in defaults_of(info.options))}
        assert set(model_rules(name)) == model_keys(name) - {"model.name"}


def test_model_yamls_only_override_declared_options():
    for path in sorted((EXPERIMENTS / "models").glob("*.yaml")):
        model = load_model_spec(path)["model"]
        info = model_info(model["name"])
        defaults = defaults_of(info.options)
        unknown = sorted(set(model) - {"name"} - set(defaults))
        assert not unknown, f"{path.name}: {unknown} are not options of {info.name}"
        repeats = {k for k, v in model.items() if k != "name" and _same(v, defaults[k])}
        if path.stem in KEPT_FOR_RUN_IDS:
            assert repeats == KEPT_FOR_RUN_IDS[path.stem], path.name
        else:  # a variant written as its differences (`extends:`) inherits the parent's kept keys
            assert repeats <= KEPT_FOR_RUN_IDS[load_yaml(path)["extends"]], path.name


def test_options_of_fills_the_builder_defaults():
    o = options_of({"name": "luseg", "contrastive_weight": 0})
    assert o.contrastive_weight == 0 and o.contrast_source == "depth" and o.temperature == 0.5
    assert options_of({"name": "luseg", "dropped_long_ago": 1}).contrastive_weight == 1.0
    assert options_of({"name": "not_registered"}) is None
