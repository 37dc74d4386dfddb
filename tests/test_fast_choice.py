"""The measured choice of `fast` on a CPU (luseg.inference.choice, choice_cache): the pick, the round-robin
timing, the parity filter, the cache, and one real choice on a small model."""

from __future__ import annotations

import json

import pytest
import torch
from torch import nn

from luseg.errors import LusegError
from luseg.inference import choice, choice_cache
from luseg.inference.choice import decide, pick, round_robin, separated
from luseg.inference.cpu_forms import Form
from luseg.inference.precision import prepared

CPU = torch.device("cpu")


class Clock:
    """A fake perf_counter: each form's call advances it by that form's next scripted duration."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def scripted(name: str, clock: Clock, ms: list[float], log: list[str], logits: torch.Tensor) -> Form:
    """A form whose calls take `ms[0]`, `ms[1]`, ... (the last one repeated) on `clock` and give `logits`."""
    durations = iter(ms)
    last = [ms[-1]]

    def fn(_inputs):
        last[0] = next(durations, last[0])
        clock.now += last[0] / 1e3
        log.append(name)
        return {"logits": logits}

    return Form(name, fn, {})


def rounded(times: dict[str, list[float]]) -> dict[str, list[float]]:
    return {k: [round(t, 6) for t in v] for k, v in times.items()}  # the fake clock adds ms / 1e3 in floats


def logits_with(flipped: int, pixels: int = 1000) -> torch.Tensor:
    """[1, 3, 1, pixels] logits: class 0 everywhere but the first `flipped` pixels (class 1)."""
    out = torch.zeros(1, 3, 1, pixels)
    out[0, 0] = 1.0
    out[0, 1, 0, :flipped] = 2.0
    return out


class FakeForms:
    """Stands for a FormSet: opens scripted forms (or fails to build the ones in `broken`) and counts opens."""

    def __init__(self, timings: dict[str, list[float]], flips: dict[str, int] | None = None, broken=()):
        self.clock, self.log, self.opened = Clock(), [], []
        self.timings, self.flips, self.broken = timings, flips or {}, set(broken)

    def open(self, name: str) -> Form:
        self.opened.append(name)
        if name in self.broken:
            raise RuntimeError(f"no kernel for {name}\nsecond line")
        ms = self.timings[name]
        return scripted(name, self.clock, ms, self.log, logits_with(self.flips.get(name, 0)))


def test_pick_is_the_lowest_median_and_a_tie_keeps_the_earlier_form():
    times = {"eager_fp32": [10, 11, 30], "torch_fp32_cl": [9, 12, 12], "ort_fp32": [8, 100, 100]}
    assert pick(times) == "eager_fp32"  # medians 11, 12, 100: a fast minimum is not enough
    assert pick({"ort_fp32": [5, 5, 5], "eager_fp32": [5, 5, 5]}) == "eager_fp32"
    assert pick({"ort_fp32": [4, 5, 6], "eager_fp32": [5, 6, 7]}) == "ort_fp32"


def test_separated_needs_the_winners_slowest_below_every_others_fastest():
    assert separated({"eager_fp32": [10, 11], "ort_fp32": [7, 9]})
    assert not separated({"eager_fp32": [10, 11], "ort_fp32": [7, 10.5]})


def test_round_robin_rotates_the_order_and_stops_once_separated():
    forms = FakeForms({"eager_fp32": [100], "torch_fp32_cl": [90], "ort_fp32": [60]})
    calls = {n: forms.open(n) for n in ("eager_fp32", "torch_fp32_cl", "ort_fp32")}
    times = round_robin(calls, min_rounds=3, max_rounds=7, budget_s=1e9, clock=forms.clock)
    assert rounded(times) == {"eager_fp32": [100.0] * 3, "torch_fp32_cl": [90.0] * 3, "ort_fp32": [60.0] * 3}
    assert forms.log == [
        "eager_fp32", "torch_fp32_cl", "ort_fp32",
        "torch_fp32_cl", "ort_fp32", "eager_fp32",
        "ort_fp32", "eager_fp32", "torch_fp32_cl",
    ]  # fmt: skip


def test_round_robin_goes_on_while_the_times_overlap_up_to_its_limits():
    overlapping = {"eager_fp32": [100, 80], "ort_fp32": [90]}  # eager 100 then 80, 80, ...: never apart
    forms = FakeForms(overlapping)
    calls = {n: forms.open(n) for n in overlapping}
    times = round_robin(calls, min_rounds=3, max_rounds=5, budget_s=1e9, clock=forms.clock)
    assert len(times["eager_fp32"]) == len(times["ort_fp32"]) == 5  # the round limit
    forms = FakeForms(overlapping)
    calls = {n: forms.open(n) for n in overlapping}
    times = round_robin(calls, min_rounds=3, max_rounds=50, budget_s=0.5, clock=forms.clock)
    assert len(times["ort_fp32"]) == 3  # 3 rounds of 170-190 ms are past a 0.5 s budget: stop


def test_a_candidate_failing_parity_or_its_build_is_never_timed_or_chosen():
    forms = FakeForms(
        {"eager_fp32": [100], "torch_fp32_cl": [90], "ort_fp32": [10], "ort_int8": [20]},
        flips={"ort_fp32": 6, "ort_int8": 10},  # 99.4 % < 99.5 % (fp32 target); 99.0 % meets int8's 99 %
        broken={"torch_fp32_nchw"},
    )
    names = ("eager_fp32", "torch_fp32_nchw", "torch_fp32_cl", "ort_fp32", "ort_int8")
    got = choice.measure(forms, names, clock=forms.clock, min_rounds=3, budget_s=1e9)
    assert got.form == "ort_int8" and got.why == "measured"
    assert set(got.median_ms) == {"eager_fp32", "torch_fp32_cl", "ort_int8"}
    assert {k: round(v, 6) for k, v in got.median_ms.items()} == {
        "eager_fp32": 100.0,
        "torch_fp32_cl": 90.0,
        "ort_int8": 20.0,
    }
    assert got.same_class == {"eager_fp32": 1.0, "torch_fp32_cl": 1.0, "ort_fp32": 0.994, "ort_int8": 0.99}
    assert got.excluded["ort_fp32"] == "parity: same class 99.400 % < 99.5 %"
    assert got.excluded["torch_fp32_nchw"] == "build failed: no kernel for torch_fp32_nchw second line"
    assert forms.log.count("ort_fp32") == 1  # its parity forward only
    assert got.rounds == 3 and rounded(got.spread_ms)["ort_int8"] == [20.0, 20.0]


def test_when_nothing_beats_eager_fast_is_eager():
    forms = FakeForms({"eager_fp32": [100], "torch_fp32_cl": [110], "ort_fp32": [105]})
    got = choice.measure(forms, ("eager_fp32", "torch_fp32_cl", "ort_fp32"), clock=forms.clock)
    assert got.form == "eager_fp32"


AVX2 = (("eager_fp32", "torch_fp32_nchw", "torch_fp32_cl", "ort_fp32"), {"ort_int8": "no VNNI"})
TIMINGS = {"eager_fp32": [100], "torch_fp32_nchw": [95], "torch_fp32_cl": [80], "ort_fp32": [70]}


def key(**change):
    return {**choice_cache.cache_key("net:abc", {"rgb": torch.zeros(1, 3, 32, 32)}), **change}


def test_the_cache_hits_misses_and_is_measured_again_on_request(tmp_path, monkeypatch):
    monkeypatch.setattr(choice, "this_cpu_candidates", lambda: AVX2)
    path = tmp_path / "cache" / "fast_forms.json"
    first = FakeForms(TIMINGS)
    got = decide(first, key(), "auto", path, clock=first.clock, budget_s=1e9)
    assert got.form == "ort_fp32" and got.why == "measured" and got.not_candidates == {"ort_int8": "no VNNI"}
    stored = json.loads(path.read_text())["entries"]
    assert [e["key"] for e in stored.values()] == [key()] and len(first.log) > 4

    again = FakeForms(TIMINGS)
    hit = decide(again, key(), "auto", path)
    assert hit.form == "ort_fp32" and hit.why == "cached" and again.opened == [] and again.log == []
    assert hit.median_ms == got.median_ms and hit.measured_at == got.measured_at  # what was measured then

    for changed in (key(threads=99), key(model="net:other"), key(inputs={"rgb": [1, 3, 64, 64]})):
        other = FakeForms({**TIMINGS, "torch_fp32_cl": [50]})
        miss = decide(other, changed, "auto", path, clock=other.clock, budget_s=1e9)
        assert miss.why == "measured" and miss.form == "torch_fp32_cl" and other.log
    assert len(json.loads(path.read_text())["entries"]) == 4  # the first entry is kept beside them

    remeasured = FakeForms({**TIMINGS, "eager_fp32": [10]})
    fresh = decide(remeasured, key(), "measure", path, clock=remeasured.clock, budget_s=1e9)
    assert fresh.why == "measured" and fresh.form == "eager_fp32"
    assert decide(FakeForms(TIMINGS), key(), "auto", path).form == "eager_fp32"  # replaced


def test_a_forced_form_measures_nothing_and_a_torn_cache_is_a_miss(tmp_path, monkeypatch):
    monkeypatch.setattr(choice, "this_cpu_candidates", lambda: AVX2)
    path = tmp_path / "fast_forms.json"
    forced = decide(FakeForms(TIMINGS), key(), "torch_fp32_nchw", path)
    assert (forced.form, forced.why, forced.median_ms) == ("torch_fp32_nchw", "forced", {})
    assert not path.exists()
    path.write_text('{"entries": {"x": ')
    forms = FakeForms(TIMINGS)
    assert decide(forms, key(), "auto", path, clock=forms.clock, budget_s=1e9).why == "measured"
    assert len(json.loads(path.read_text())["entries"]) == 1


def test_the_cache_file_and_the_mode_come_from_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("LUSEG_FAST_CACHE", str(tmp_path / "mine.json"))
    assert choice_cache.cache_path() == tmp_path / "mine.json"
    monkeypatch.delenv("LUSEG_FAST_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert choice_cache.cache_path() == tmp_path / "xdg" / "luseg" / "fast_forms.json"
    monkeypatch.setenv("LUSEG_FAST_FORM", "measure")
    assert choice.mode_of(None) == "measure" and choice.mode_of("ort_fp32") == "ort_fp32"
    monkeypatch.setenv("LUSEG_FAST_FORM", "fastest")
    with pytest.raises(
        LusegError, match=r"^fast form 'fastest' \(--fast-form / LUSEG_FAST_FORM\): expected auto"
    ):
        choice.mode_of(None)


class SmallNet(nn.Module):
    """Two conv + BatchNorm + ReLU blocks on rgb and depth, a bilinear upsample: folds, exports, runs."""

    def __init__(self) -> None:
        super().__init__()
        self.rgb = nn.Sequential(nn.Conv2d(3, 16, 3, padding=1), nn.BatchNorm2d(16), nn.ReLU())
        self.depth = nn.Sequential(nn.Conv2d(1, 16, 3, padding=1), nn.BatchNorm2d(16), nn.ReLU())
        self.head = nn.Conv2d(16, 3, 1)

    def forward(self, batch):
        x = self.rgb(batch["rgb"]) + self.depth(batch["depth"])
        x = nn.functional.avg_pool2d(x, 2)
        return {"logits": nn.functional.interpolate(self.head(x), scale_factor=2.0, mode="bilinear")}


@pytest.mark.real_cpu_form
def test_a_real_choice_is_measured_once_then_cached(monkeypatch):
    torch.manual_seed(0)
    model = SmallNet().eval()
    for bn in (model.rgb[1], model.depth[1]):
        bn.running_mean.uniform_(-0.2, 0.2), bn.running_var.uniform_(0.5, 2.0)
    batch = {"rgb": torch.rand(1, 3, 64, 64), "depth": torch.rand(1, 1, 64, 64)}
    with torch.no_grad():
        ref = model(batch)["logits"]
    with prepared("fast", model, batch, CPU) as (fn, inputs, facts):
        out = fn(inputs)["logits"]
    measured = facts["fast_choice"]
    names, _ = choice.this_cpu_candidates()
    assert facts["fast_form_why"] == "measured" and facts["fast_form"] in names
    assert set(measured["median_ms"]) | set(measured["excluded"]) == set(
        names
    )  # every candidate: timed or why not
    assert measured["rounds"] >= 3 and measured["cpu_flags"] == measured["key"]["cpu_flags"]
    assert facts["fast_form"] == min(measured["median_ms"], key=measured["median_ms"].get)
    assert all(v >= 0.995 for k, v in measured["same_class"].items() if k in measured["median_ms"])
    assert (out.float() - ref).abs().max() < 1e-3 * ref.abs().max() + 1e-4 or "bf16" in facts["fast_form"]
    assert model.training is False and model.rgb[0].weight.is_contiguous()  # the model is as it was

    def no_timing(*args, **kwargs):
        raise AssertionError("a cached choice times nothing")

    monkeypatch.setattr(choice, "round_robin", no_timing)
    with prepared("fast", model, batch, CPU) as (fn, inputs, facts):
        again = fn(inputs)["logits"]
    assert facts["fast_form_why"] == "cached" and facts["fast_form"] == measured["form"]
    assert facts["fast_choice"]["median_ms"] == measured["median_ms"]
    assert torch.equal(again, out)
