"""``lfo bench em``'s result shape: the keys the README and CI read, on one tiny case (no timing asserted).

Why here and not in test_cli.py: the benchmark's own fields (the hmmlearn implementation compared against,
the pinned threads, the per-round ratio spread, the feature-CPT row) are this module's contract; the CLI
test only checks that the command runs.
"""

from __future__ import annotations

import json

import pytest

from lfo_learner.benchmarks import em


@pytest.fixture(scope="module")
def result() -> dict:
    return em.run(cases=((1000, 4),), repeats=1, iters=3, threads=(1,), features=True)


def test_run_keeps_the_cli_keys_and_adds_the_comparison(result: dict) -> None:
    (case,) = result["cases"]
    assert set(case) >= {"T", "states", "lfo_step_iters_per_s", "hmmlearn_step_iters_per_s"}
    assert set(case) >= {"threads", "hmmlearn_implementation", "ratio_median", "ratio_min", "ratio_max", "rounds"}
    assert (case["T"], case["states"], case["threads"], case["rounds"]) == (1000, 4, 1, 1)
    assert case["lfo_step_iters_per_s"] > 0 and case["hmmlearn_step_iters_per_s"] > 0
    by_impl = case["hmmlearn_step_iters_per_s_by_implementation"]
    assert set(by_impl) == set(em.HMMLEARN_IMPLEMENTATIONS)
    # the baseline is hmmlearn's fastest implementation of this run
    assert case["hmmlearn_step_iters_per_s"] == max(by_impl.values())
    assert by_impl[case["hmmlearn_implementation"]] == case["hmmlearn_step_iters_per_s"]
    assert case["ratio_min"] <= case["ratio_median"] <= case["ratio_max"]
    assert case["lfo_iterations_run"] >= 2 and case["hmmlearn_iterations_run"] >= 2
    assert result["threads"] == [1] and "blas" in result["environment"]
    json.dumps(result)  # what --json prints


def test_feature_cpts_are_an_extra_row(result: dict) -> None:
    (case,) = result["cases"]
    if result["features"] == "unavailable":
        assert "features" not in case
        return
    assert result["features"] == "measured"
    f = case["features"]
    assert f["cpt"] == "features" and f["step_iters_per_s"] > 0 and f["rounds"] == 1
    assert f["ratio_min"] <= f["ratio_median"] <= f["ratio_max"]
    # the recommended LfODBN's CPTs are timed too: the fit cost a default `lfo train` pays
    r = case["recommended"]
    assert r["config"] == em.recommended_cpt() and r["cpt"] == r["config"]["cpt"] != "tabular"
    assert r["step_iters_per_s"] > 0 and r["rounds"] == 1 and r["ratio_min"] <= r["ratio_median"] <= r["ratio_max"]


def test_text_names_the_implementation_and_threads(result: dict) -> None:
    text = em.format_text(result)
    assert result["cases"][0]["hmmlearn_implementation"] in text
    assert "threads pinned" in text


def test_bad_options_are_one_line_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert em.main(["--threads", "999", "--repeats", "1", "--iters", "2", "--no-features"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("lfo bench em:") and "999" in err and "\n" not in err
    with pytest.raises(SystemExit) as exc:
        em.main(["--threads", "0"])
    assert exc.value.code == 2
