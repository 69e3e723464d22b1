"""Which feature spec each behaviour drives with: the per-expert choice, made on development maps.

Why per expert: the perception that lets one behaviour be driven can mislead another. On the development maps
the frontier lets the explorer clean every map and costs STR half its maps; "blocked" helps STR and ZZ and
not the explorer. A person teaching one behaviour to one robot chooses the spec for that behaviour, and
:func:`choose_specs` makes that choice the way the controller is chosen (:func:`choose_policy`): on seeded
development maps, never the test maps, with the default controller. ``lfo experiment controller
--feature-spec A,B,...`` runs it; ``lfo experiment closed-loop --feature-spec SPEC,EXPERT=SPEC`` drives with
a choice (its default, :data:`~lfo_learner.learning.control_default.DEFAULT_GRID_SPECS`, came from here).

Pure Python (no rclpy).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from lfo_learner.data.errors import FeatureSpecError
from lfo_learner.data.spec import FeatureSpec
from lfo_learner.learning.control_default import DEFAULT_POLICY


def parse_expert_specs(text: str | None, default: str | Mapping[str, str]) -> tuple[str, dict[str, str]]:
    """``"SPEC"`` or ``"SPEC,EXPERT=SPEC,..."`` (either part optional) -> (the spec for every other expert,
    {expert (lower case): spec}). ``default`` is a spec name, or a mapping with the key ``"*"`` for the others;
    None or "" is ``default`` itself. A plain SPEC replaces the default entirely (every expert not named gets
    it); ``EXPERT=SPEC`` entries alone change those experts and keep the default's other choices. An entry is
    ``EXPERT=SPEC`` when the part before ``=`` is a plain name (so a spec path may hold ``=``)."""
    if isinstance(default, str):
        base, per = default, {}
    else:
        base, per = str(default["*"]), {str(k).lower(): str(v) for k, v in default.items() if k != "*"}
    if not text:
        return base, per
    plain: list[str] = []
    given: dict[str, str] = {}
    for part in (p.strip() for p in str(text).split(",")):
        if not part:
            raise FeatureSpecError(f"--feature-spec {text!r}: an empty entry")
        expert, eq, name = (s.strip() for s in part.partition("="))
        if eq and (expert.isidentifier() or not expert):
            if not expert or not name:
                raise FeatureSpecError(f"--feature-spec {text!r}: {part!r} is not EXPERT=SPEC")
            if expert.lower() in given:
                raise FeatureSpecError(f"--feature-spec {text!r}: expert {expert!r} is given twice")
            given[expert.lower()] = name
        else:
            plain.append(part)
    if len(plain) > 1:
        raise FeatureSpecError(f"--feature-spec {text!r}: one spec for the other experts, not {len(plain)} "
                               "(per expert: EXPERT=SPEC)")
    if plain:  # a plain spec is every expert's but the named ones: the default's per-expert choices go
        return plain[0], given
    return base, {**per, **given}


def specs_for(experts: Sequence[str], base: str, per: Mapping[str, str]) -> dict[str, str]:
    """{expert: spec name} for ``experts`` (FeatureSpecError naming experts ``per`` gives that are not there)."""
    wanted = [e.lower() for e in experts]
    extra = sorted(set(per) - set(wanted))
    if extra:
        raise FeatureSpecError(f"--feature-spec names experts {', '.join(extra)}, which are not driven here "
                               f"({', '.join(wanted)})")
    return {e: per.get(e, base) for e in wanted}


def choose_specs(experts: Sequence[str], specs: Sequence[str], *, seeds: Sequence[int] = (0,),
                 world: str = "grid", n_train: int = 6, n_test: int = 6, steps: int = 1000,
                 candidate: tuple[str, float] = DEFAULT_POLICY, workers: int | None = None) -> dict[str, Any]:
    """Every spec (a name or path, as ``--feature-spec`` takes it), driven by ``candidate`` on the development
    maps of every seed (:func:`~lfo_learner.learning.closed_loop.choose_policy`): per spec and expert the mean
    share of held-out maps where the goal is met (and the mean steps ratio), per seed the score, and per
    expert the best spec (the highest share; ties: the lower steps ratio, then the earlier spec)."""
    from lfo_learner.learning.closed_loop import check_spec, choose_policy, world_class

    if not specs or not seeds or not experts:
        raise ValueError("choose_specs needs experts, specs and seeds")
    key = candidate[0] if candidate[0] != "sharpen" else f"sharpen@{candidate[1]:g}"
    table: dict[str, dict[str, Any]] = {}
    loaded = [FeatureSpec.load(name) for name in specs]  # every name, and the world's use of it, checked first
    env_cls = world_class(world)
    probe = env_cls(env_cls.development_maps(1, int(seeds[0]))[0], experts[0], seed=int(seeds[0]))
    for spec in loaded:
        check_spec(spec, probe)
    for name, spec in zip(specs, loaded):
        per_seed = [choose_policy(experts, spec, world=world, n_train=n_train, n_test=n_test, steps=steps,
                                  seed=int(s), candidates=(candidate,), workers=workers)["scores"][key]
                    for s in seeds]
        experts_out: dict[str, dict[str, Any]] = {}
        for e in experts:
            got = [p["experts"][e] for p in per_seed if e in p["experts"]]
            ratios = [g["steps_ratio"] for g in got if g.get("steps_ratio") is not None]
            # rounded: the same shares in another seed order must tie exactly (the tie-break below)
            experts_out[e] = {"goal": got[0]["goal"], "share": round(float(np.mean([g["share"] for g in got])), 9),
                              "steps_ratio": float(np.mean(ratios)) if ratios else None}
        table[name] = {"experts": experts_out, "scores": [float(p["score"]) for p in per_seed],
                            "score": float(np.mean([p["score"] for p in per_seed]))}
    names = list(specs)
    best: dict[str, str] = {}
    for e in experts:
        def rank(i: int, e: str = e) -> tuple[float, float, int]:
            x = table[names[i]]["experts"][e]
            ratio = x["steps_ratio"] if x["steps_ratio"] is not None else 0.0
            return (-x["share"], ratio, i)

        best[e] = names[min(range(len(names)), key=rank)]
    return {"specs": table, "best": best, "controller": key, "seeds": [int(s) for s in seeds]}


__all__ = ["choose_specs", "parse_expert_specs", "specs_for"]
