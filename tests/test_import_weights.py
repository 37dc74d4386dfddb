"""`luseg import-weights` and `luseg predict --logits` (luseg/interop/import_weights.py, luseg/evaluation/predict.py).

Paper size: the mapping tables (each model's registered `reference`, beside its builder) cover the reference classes' state_dict keys (shared/fixtures/reference_keys,
ResNet-152 / MiT-B2) exactly, shape for shape, built on the meta device (no forward). Small sizes: our
randomised model → reference names (the inverse mapping) → import → the same logits, bit for bit; the
same through the CLI on real PNG files, with a DataParallel `module.` prefix inside {'state_dict': ...}.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from conftest import reference_fixture

from luseg.cli import main
from luseg.config import merge, resolve
from luseg.data.toy import write_toy_dataset
from luseg.evaluation.evaluate import inference_config, load_run_model
from luseg.interop.import_weights import reference_of
from luseg.models.registry import build_model
from luseg.nn.weights import load_state
from luseg.runs import Run, read_json

KEYS = reference_fixture("reference_keys")
needs_keys = pytest.mark.skipif(not KEYS.is_dir(), reason="shared/fixtures/reference_keys not present")
REPORT_RUNS = Path(__file__).parent / "fixtures" / "runs"

SMALL = {  # tiny, non-paper sizes: seconds on a CPU
    "luseg_rgb": {"model.encoder_depth": 18},
    "luseg": {"model.encoder_depth": 18},
    "inconseg": {"model.encoder_depth": 18},
    "potcrackseg": {"model.backbone": "b0", "model.embed_dim": 32},
    "clft": {"model.variant": "tiny", "model.vit_depth": 4, "model.resample_dim": 32, "model.as_coded": True},
}


def reference_keys(name: str) -> dict[str, list[int]]:
    out = {}
    for line in (KEYS / f"{name}.txt").read_text().splitlines():
        key, shape = line.split(" ", 1)
        out[key] = json.loads(shape)
    return out


def small_model(name: str, seed: int = 0) -> torch.nn.Module:
    """Our model at a small size with every weight and BN statistic randomised, in eval mode."""
    torch.manual_seed(seed)
    model = build_model(inference_config(resolve(name, "smoke", "reference", SMALL[name])))
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.running_mean.normal_(0, 0.1)
                m.running_var.uniform_(0.5, 1.5)
                m.weight.normal_(1, 0.1)
                m.bias.normal_(0, 0.1)
        for p in model.parameters():
            p.add_(0.01 * torch.randn_like(p))
    return model.eval()


def reference_names(name: str, keys: list[str]) -> dict[str, str]:
    return reference_of(name).reference_names(keys)


def as_reference(name: str, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Our state_dict in the reference's names (the inverse of the import mapping)."""
    return {ref: state[ours].clone() for ours, ref in reference_names(name, list(state)).items()}


def frame(h: int = 64, w: int = 96, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {"rgb": torch.rand(1, 3, h, w, generator=g), "depth": torch.rand(1, 1, h, w, generator=g)}


# --- the tables against the reference key lists (paper size, no forward) ------------------------------


@needs_keys
@pytest.mark.parametrize("name", ["luseg", "luseg_rgb", "inconseg", "potcrackseg"])
def test_mapping_covers_the_reference_keys_exactly_at_paper_size(name):
    ref = reference_keys(name)
    with torch.device("meta"):
        model = build_model(inference_config(resolve(name, "paper", "reference")))
    own = model.state_dict()
    table = reference_names(name, list(own))
    assert set(table.values()) <= set(ref), sorted(set(table.values()) - set(ref))[:3]
    assert all(list(own[k].shape) == ref[r] for k, r in table.items())
    reference = reference_of(name)
    unused = sorted(set(ref) - set(table.values()))
    assert all(k.startswith(reference.unused) for k in unused)
    # The real import filter on tensors of the fixture's shapes (meta: names and shapes only).
    state = {k: torch.empty(s, device="meta") for k, s in ref.items()}
    mapped, skipped = reference.filter(state, model), reference.skipped(state, list(own))
    assert sorted(skipped) == unused and set(mapped) == set(own)
    expected_unused = {"luseg": 5 * 43 + 24, "luseg_rgb": 2346 - 1175, "inconseg": 0, "potcrackseg": 0}
    assert len(unused) == expected_unused[name]
    if name in ("inconseg", "potcrackseg"):  # the models whose names differ: every rename is used
        used = {r.ours for r in reference.renames if any(k.startswith(r.ours) for k in own)}
        assert used == {r.ours for r in reference.renames}


@needs_keys
@pytest.mark.parametrize("backbone", ["b0", "b4"])
def test_potcrackseg_other_mit_sizes_have_the_reference_key_pattern(backbone):
    """PotCrackSeg-XB differs from 2B only in block counts and widths (dual_segformer.py)."""

    def pattern(keys):
        return {re.sub(r"block(\d)\.\d+\.", r"block\1.N.", k) for k in keys}

    cfg = resolve("potcrackseg", "paper", "reference", {"model.backbone": backbone})
    with torch.device("meta"):
        own = build_model(inference_config(cfg)).state_dict()
    assert pattern(reference_names("potcrackseg", list(own)).values()) == pattern(
        reference_keys("potcrackseg")
    )


# --- forward equivalence at small sizes -------------------------------------------------------------


@pytest.mark.parametrize("name", list(SMALL))
def test_reference_named_weights_give_our_logits(name):
    ours = small_model(name)
    reference = as_reference(name, ours.state_dict())
    marker = {"inconseg": "fusion1.feature_conv1.weight", "potcrackseg": "backbone.extra_block1.0.attn.kv.weight",
              "clft": "transformer_encoders.blocks.0.attn.qkv.weight"}.get(name)  # fmt: skip
    assert marker is None or marker in reference
    imported = build_model(inference_config(resolve(name, "smoke", "reference", SMALL[name])))
    load_state(imported, reference, "ref.pth", name, reference_of(name).filter)
    skipped = reference_of(name).skipped(reference, list(imported.state_dict()))
    imported.eval()
    x = frame()
    with torch.no_grad():
        assert torch.equal(imported(x)["logits"], ours(x)["logits"])
    assert skipped == []


# --- through the command line -------------------------------------------------------------------------


def write_frame(folder: Path, h: int, w: int, seed: int = 0) -> tuple[Path, Path, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = rng.integers(0, 65536, (h, w), dtype=np.uint16)
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / "rgb.png"), rgb[:, :, ::-1])
    cv2.imwrite(str(folder / "depth.png"), depth)
    return folder / "rgb.png", folder / "depth.png", rgb, depth


@pytest.fixture(scope="module")
def released(tmp_path_factory):
    """(checkpoint path, our model, its reference-named state) of a LunarSeg_final.pth-like file: LuSeg_S
    keys incl. the unused depth decoder and fusion modules, saved from DataParallel in a dict."""
    base = tmp_path_factory.mktemp("import")
    model = small_model("luseg", seed=1)
    reference = as_reference("luseg", model.state_dict())
    inconseg = small_model("inconseg").state_dict()  # donor of the unused modules' keys and shapes
    unused = {k: v for k, v in inconseg.items() if k.startswith(reference_of("luseg").unused)}
    path = base / "LunarSeg_final.pth"
    torch.save(
        {"epoch": 60, "state_dict": {f"module.{k}": v for k, v in {**reference, **unused}.items()}}, path
    )
    return path, model, sorted(unused)


def test_cli_import_then_predict_logits_reproduce_the_forward(released, tmp_path, capsys):
    path, model, unused = released
    run = tmp_path / "runs" / "main" / "luseg-imported"
    args = ["import-weights", str(path), "--model", "luseg", "--profile", "smoke", "--out", str(run)]
    assert main(args) == 0
    assert f"skipped {len(unused)} unused" in capsys.readouterr().out
    prov = read_json(run / "provenance.json")
    assert prov["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest() and prov["file"] == path.name
    assert sorted(prov["skipped_unused"]) == unused and prov["tensors"]["loaded"] == len(model.state_dict())
    cfg = Run(run).read_config()
    assert cfg["imported"]["file"] == "LunarSeg_final.pth" and cfg["data"]["depth_mode"] == "max"
    assert Run(run).is_done() and Run(run).env.is_file()
    loaded, _, ckpt = load_run_model(Run(run))
    assert ckpt["selected_on"] == "imported (LunarSeg_final.pth)" and "epoch" not in ckpt
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in loaded.state_dict().items())

    # The same PNGs through predict --logits and through our forward (RGB / 255, depth / image max).
    rgb_png, depth_png, rgb, depth = write_frame(tmp_path / "frame", 64, 96)
    out = tmp_path / "logits.npy"
    assert main(["predict", "--run", str(run), "--rgb", str(rgb_png), "--depth", str(depth_png),
                 "--logits", str(out)]) == 0  # fmt: skip
    x = {"rgb": torch.from_numpy(rgb.astype(np.float32) / 255).permute(2, 0, 1)[None],
         "depth": torch.from_numpy(depth.astype(np.float32) / np.float32(depth.max()))[None, None]}  # fmt: skip
    with torch.no_grad():
        expected = model(x)["logits"][0].numpy()
    logits = np.load(out)
    assert logits.dtype == np.float32 and logits.shape == (3, 64, 96)
    assert np.abs(logits - expected).max() <= 1e-5 * max(1.0, np.abs(expected).max())
    assert np.mean(logits.argmax(0) == expected.argmax(0)) == 1.0

    # A frame at another size: logits come back at the input size (bilinear), labels agree in shape.
    rgb_png, depth_png, _, _ = write_frame(tmp_path / "big", 80, 120, seed=1)
    labels = tmp_path / "labels.png"
    assert main(["predict", "--run", str(run), "--rgb", str(rgb_png), "--depth", str(depth_png),
                 "--logits", str(out), "--labels", str(labels)]) == 0  # fmt: skip
    assert np.load(out).shape == (3, 80, 120) and cv2.imread(str(labels), cv2.IMREAD_UNCHANGED).shape == (
        80,
        120,
    )


def test_imported_run_is_evaluated_and_reported_like_a_trained_run(released, tmp_path, capsys):
    from luseg.report.build import build_tables
    from luseg.viz.selection import label_configs

    path, _, _ = released
    runs = tmp_path / "runs"
    shutil.copytree(REPORT_RUNS, runs, symlinks=True)  # a smoke runs folder with sweep manifests
    run = runs / "main" / "luseg-published"
    assert (
        main(["import-weights", str(path), "--model", "luseg", "--profile", "smoke", "--out", str(run)]) == 0
    )
    data = write_toy_dataset(tmp_path / "toy", size=(64, 96))
    assert main(["evaluate", str(run), "--data", str(data)]) == 0
    assert "test: 5 images" in capsys.readouterr().out
    assert read_json(Run(run).eval_json("test"))["selected_on"] == "imported (LunarSeg_final.pth)"
    tables, _ = build_tables(runs, tmp_path / "reports", "smoke")
    assert "| imported: LunarSeg_final.pth |" in tables["main"].markdown()
    trained = Run(runs / "main" / "luseg-577fe2258a").read_config()
    assert label_configs([Run(run).read_config(), trained]) == ["imported: LunarSeg_final.pth", "luseg"]


def test_clft_maps_its_vit_and_decoder_and_refuses_a_waymo_head(tmp_path, capsys):
    ours = small_model("clft")
    reference = as_reference("clft", ours.state_dict())
    extras = {
        "transformer_encoders.norm.weight": torch.ones(192),
        "transformer_encoders.head.weight": torch.zeros(10, 192),
    }
    path = tmp_path / "checkpoint_313.pth"
    torch.save({"epoch": 313, "model_state_dict": {**reference, **extras}}, path)
    overrides = [f"{k}={json.dumps(v)}" for k, v in SMALL["clft"].items()]
    run = tmp_path / "clft"
    assert main(["import-weights", str(path), "--model", "clft", "--profile", "smoke", "--out", str(run),
                 "--set", *overrides]) == 0  # fmt: skip
    assert sorted(read_json(run / "provenance.json")["skipped_unused"]) == sorted(extras)
    loaded, cfg, _ = load_run_model(Run(run))
    assert cfg["model"]["as_coded"] is True
    with torch.no_grad():
        assert torch.equal(loaded.eval()(frame())["logits"], ours(frame())["logits"])

    # --vit-out: the ViT alone, in timm names, is what clft's model.pretrained loads.
    vit = tmp_path / "vit.pth"
    assert main(["import-weights", str(path), "--model", "clft", "--vit-out", str(vit)]) == 0
    cfg = merge(resolve("clft", "smoke", "reference", SMALL["clft"]), {"model": {"pretrained": str(vit)}})
    fresh = build_model(inference_config(cfg))
    assert all(torch.equal(v, ours.vit.state_dict()[k]) for k, v in fresh.vit.state_dict().items())

    # A released (4-class Waymo) head does not fit K = 3: one line naming the key.
    waymo = dict(reference, **{"head_segmentation.head.4.weight": torch.zeros(4, 4, 1, 1),
                               "head_segmentation.head.4.bias": torch.zeros(4)})  # fmt: skip
    torch.save({"model_state_dict": waymo}, path)
    capsys.readouterr()
    assert main(["import-weights", str(path), "--model", "clft", "--profile", "smoke", "--out", str(tmp_path / "w"),
                 "--set", *overrides]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "checkpoint_313.pth: does not match clft" in err
    assert "head_segmentation.head.4.weight [4, 4, 1, 1] (here [3, 4, 1, 1])" in err


# --- refusals: one line naming the file, exit 2 ----------------------------------------------------------


def test_foreign_torn_and_mismatched_files_are_one_line_and_exit_2(released, tmp_path, capsys):
    path, _, _ = released
    data = path.read_bytes()

    def refused(file: Path, model: str = "luseg", out: Path | None = None) -> str:
        capsys.readouterr()
        args = [
            "import-weights",
            str(file),
            "--model",
            model,
            "--profile",
            "smoke",
            "--out",
            str(out or tmp_path / "r"),
        ]
        assert main(args) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("error: ")
        return err

    torn = tmp_path / "torn.pth"
    torn.write_bytes(data[: len(data) // 2])
    assert "torn.pth: cannot read luseg checkpoint" in refused(torn)
    foreign = tmp_path / "notes.pth"
    foreign.write_text("not a checkpoint\n")
    assert "notes.pth: cannot read" in refused(foreign)
    torch.save({"lr": 0.01, "epoch": 3}, tmp_path / "optim.pth")
    assert "optim.pth: luseg checkpoint is not a state_dict of tensors" in refused(tmp_path / "optim.pth")
    assert "missing.pth: luseg checkpoint not found" in refused(tmp_path / "missing.pth")

    # Well-formed files of the wrong model or size: the first keys are named.
    err = refused(path, "potcrackseg")
    assert (
        "LunarSeg_final.pth: does not match potcrackseg (backbone tiny" in err
        and "missing ['backbone." in err
    )
    state = torch.load(path, weights_only=True)["state_dict"]
    state.pop("module.decoder_cat1.weight")
    torch.save(state, tmp_path / "cut.pth")
    assert "does not match luseg (encoder_depth 18" in (err := refused(tmp_path / "cut.pth"))
    assert "missing ['decoder_cat1.weight']" in err
    torch.save({**state, "module.decoder_cat1.weight": torch.zeros(1), "module.extra.weight": torch.zeros(1)},
               tmp_path / "odd.pth")  # fmt: skip
    assert "unexpected ['extra.weight']" in refused(tmp_path / "odd.pth")

    # An existing run folder is not replaced without --force.
    run = tmp_path / "done"
    assert (
        main(["import-weights", str(path), "--model", "luseg", "--profile", "smoke", "--out", str(run)]) == 0
    )
    assert "done: exists and is not empty" in refused(path, out=run)
    assert (
        main(
            [
                "import-weights",
                str(path),
                "--model",
                "luseg",
                "--profile",
                "smoke",
                "--out",
                str(run),
                "--force",
            ]
        )
        == 0
    )
