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
from typing import Any, NamedTuple

import numpy as np

from lfo_learner.data.errors import FeatureSpecError
from lfo_learner.data.spec import FeatureSpec
from lfo_learner.learning.control_default import DEFAULT_POLICY, STATE_WEIGHTS


class ExpertChoice(NamedTuple):
    """A per-expert option as :func:`parse_expert_specs` read it."""

    base: str  #: the value of every expert not in ``per``
    per: dict[str, str]  #: {expert (lower case): value}, the default's entries with the text's on top
    named: frozenset[str] = frozenset()  #: the experts the text itself names
    flag: str = "--feature-spec"

    def for_experts(self, experts: Sequence[str]) -> dict[str, str]:
        """{expert (lower case): value} for the experts driven. The default's entries for experts not driven
        are dropped; an expert the text names and that is not driven is an error (:func:`specs_for`)."""
        wanted = {e.lower() for e in experts}
        per = {e: v for e, v in self.per.items() if e in wanted or e in self.named}
        return specs_for(experts, self.base, per, self.flag)


def parse_expert_specs(text: str | None, default: str | Mapping[str, str], flag: str = "--feature-spec",
                       value: str = "SPEC", choices: Sequence[str] | None = None) -> ExpertChoice:
    """``"SPEC"`` or ``"SPEC,EXPERT=SPEC,..."`` (either part optional) -> (the spec for every other expert,
    {expert (lower case): spec}, the experts the text names). ``default`` is a spec name, or a mapping with the
    key ``"*"`` for the others;
    None or "" is ``default`` itself. A plain SPEC replaces the default entirely (every expert not named gets
    it); ``EXPERT=SPEC`` entries alone change those experts and keep the default's other choices. An entry is
    ``EXPERT=SPEC`` when the part before ``=`` is a plain name (so a spec path may hold ``=``). The same form
    serves other per-expert options (``--cpt-state-weights``): ``flag`` and ``value`` name it in errors, and
    ``choices``, if given, are the values it allows."""
    if isinstance(default, str):
        base, per = default, {}
    else:
        base, per = str(default["*"]), {str(k).lower(): str(v) for k, v in default.items() if k != "*"}
    if not text:
        return ExpertChoice(base, per, frozenset(), flag)
    plain: list[str] = []
    given: dict[str, str] = {}
    for part in (p.strip() for p in str(text).split(",")):
        if not part:
            raise FeatureSpecError(f"{flag} {text!r}: an empty entry")
        expert, eq, name = (s.strip() for s in part.partition("="))
        if eq and (expert.isidentifier() or not expert):
            if not expert or not name:
                raise FeatureSpecError(f"{flag} {text!r}: {part!r} is not EXPERT={value}")
            if expert.lower() in given:
                raise FeatureSpecError(f"{flag} {text!r}: expert {expert!r} is given twice")
            given[expert.lower()] = name
        else:
            plain.append(part)
    if len(plain) > 1:
        noun = "spec" if value == "SPEC" else "value"
        raise FeatureSpecError(f"{flag} {text!r}: one {noun} for the other experts, not {len(plain)} "
                               f"(per expert: EXPERT={value})")
    if choices is not None:
        for v in (*plain, *given.values()):
            if v not in choices:
                raise FeatureSpecError(f"{flag} {text!r}: {v!r} is not one of {', '.join(choices)}")
    named = frozenset(given)
    if plain:  # a plain spec is every expert's but the named ones: the default's per-expert choices go
        return ExpertChoice(plain[0], given, named, flag)
    return ExpertChoice(base, {**per, **given}, named, flag)


def specs_for(experts: Sequence[str], base: str, per: Mapping[str, str],
              flag: str = "--feature-spec") -> dict[str, str]:
    """{expert: spec name} for ``experts`` (FeatureSpecError naming experts ``per`` gives that are not there)."""
    wanted = [e.lower() for e in experts]
    extra = sorted(set(per) - set(wanted))
    if extra:
        raise FeatureSpecError(f"{flag} names experts {', '.join(extra)}, which are not driven here "
                               f"({', '.join(wanted)})")
    return {e: per.get(e, base) for e in wanted}


def check_state_weights(weights: Sequence[str], what: str) -> None:
    """ValueError (``what: ...``) unless ``weights`` are LfODBN ``cpt_state_weights`` values, at least one,
    each once."""
    if not weights or len(set(weights)) != len(weights) or any(w not in STATE_WEIGHTS for w in weights):
        raise ValueError(f"{what}: each once, of {', '.join(STATE_WEIGHTS)}")


def setting_label(spec: str, state_weights: str) -> str:
    """The name of a (spec, ``cpt_state_weights``) pair in :func:`choose_specs`' table: the spec's own name for
    the recommended "features", ``SPEC+bias`` otherwise."""
    return spec if state_weights == "features" else f"{spec}+{state_weights}"


def choose_specs(experts: Sequence[str], specs: Sequence[str], *, seeds: Sequence[int] = (0,),
                 world: str = "grid", n_train: int = 6, n_test: int = 6, steps: int = 1000,
                 candidate: tuple[str, float] = DEFAULT_POLICY, workers: int | None = None,
                 state_weights: Sequence[str] = ("features",)) -> dict[str, Any]:
    """Every spec (a name or path, as ``--feature-spec`` takes it) with every LfODBN ``cpt_state_weights`` in
    ``state_weights``, driven by ``candidate`` on the development maps of every seed
    (:func:`~lfo_learner.learning.closed_loop.choose_policy`): per setting (:func:`setting_label`) and expert the
    mean share of held-out maps where the goal is met (and the mean steps ratio), per seed the score, and per
    expert the best setting (the highest share; ties: the lower steps ratio, then the earlier setting, specs
    in the outer loop): its spec in ``best``, its state weights in ``best_state_weights``."""
    from lfo_learner.learning.closed_loop import check_spec, choose_policy, world_class

    if not specs or not seeds or not experts or not state_weights:
        raise ValueError("choose_specs needs experts, specs, state weights and seeds")
    check_state_weights(state_weights, f"state weights {', '.join(state_weights)}")
    key = candidate[0] if candidate[0] != "sharpen" else f"sharpen@{candidate[1]:g}"
    table: dict[str, dict[str, Any]] = {}
    loaded = [FeatureSpec.load(name) for name in specs]  # every name, and the world's use of it, checked first
    env_cls = world_class(world)
    probe = env_cls(env_cls.development_maps(1, int(seeds[0]))[0], experts[0], seed=int(seeds[0]))
    for spec in loaded:
        check_spec(spec, probe)
    settings = [(name, spec, w) for name, spec in zip(specs, loaded) for w in state_weights]
    for name, spec, w in settings:
        per_seed = [choose_policy(experts, spec, world=world, n_train=n_train, n_test=n_test, steps=steps,
                                  seed=int(s), candidates=(candidate,), workers=workers,
                                  config={"cpt_state_weights": w})["scores"][key]
                    for s in seeds]
        experts_out: dict[str, dict[str, Any]] = {}
        for e in experts:
            got = [p["experts"][e] for p in per_seed if e in p["experts"]]
            ratios = [g["steps_ratio"] for g in got if g.get("steps_ratio") is not None]
            # rounded: the same shares in another seed order must tie exactly (the tie-break below)
            experts_out[e] = {"goal": got[0]["goal"], "share": round(float(np.mean([g["share"] for g in got])), 9),
                              "steps_ratio": float(np.mean(ratios)) if ratios else None}
        table[setting_label(name, w)] = {"spec": name, "cpt_state_weights": w, "experts": experts_out,
                                         "scores": [float(p["score"]) for p in per_seed],
                                         "score": float(np.mean([p["score"] for p in per_seed]))}
    names = list(table)
    best: dict[str, str] = {}
    best_w: dict[str, str] = {}
    for e in experts:
        def rank(i: int, e: str = e) -> tuple[float, float, int]:
            x = table[names[i]]["experts"][e]
            ratio = x["steps_ratio"] if x["steps_ratio"] is not None else 0.0
            return (-x["share"], ratio, i)

        won = table[names[min(range(len(names)), key=rank)]]
        best[e], best_w[e] = won["spec"], won["cpt_state_weights"]
    return {"specs": table, "best": best, "best_state_weights": best_w, "controller": key,
            "seeds": [int(s) for s in seeds]}


__all__ = ["ExpertChoice", "check_state_weights", "choose_specs", "parse_expert_specs", "setting_label",
           "specs_for"]
