"""The default controller of a learner that drives: one definition, light enough for ``lfo --help``.

(policy, temperature): the best of :data:`lfo_learner.learning.closed_loop.CANDIDATES` on the development maps
(:func:`~lfo_learner.learning.closed_loop.choose_policy`, ``lfo experiment controller`` on two seeded sets; the
README's "Choosing the controller" table), never on the test maps. With the recommended LfODBN (shared emission
weights, its history init keeping repeats in one restart) sharpen at temperature 0.25 scored 0.625 on both
sets, argmax 0.54 and 0.42, sample 0.46 and 0.38. The learner node's ``control_policy``/``temperature`` and
``lfo experiment closed-loop`` default to it. ``POLICIES`` are the controllers there are (the node's parameter
choices and :class:`~lfo_learner.learning.closed_loop.Controller`'s).

``DEFAULT_GRID_SPEC``: the feature spec a learner that drives the vacuum world learns with, the default of
``lfo experiment controller`` and, for the experts ``DEFAULT_GRID_SPECS`` does not name, of ``lfo experiment
closed-loop`` on the grid. ``vacuum_blocked`` (the paper's
scan, each beam's "adjacent" bit replaced by "blocked", a derived feature) scored 0.722 against the paper spec's
0.611 (sharpen at 0.25, six seeded development sets, higher on five and level on one), the frontier 0.625;
with it sharpen at 0.25 is still the best controller (0.750 and 0.667 on the two sets above).
(``docs/feature_cpts.md``, "Blocked".)
"""

from __future__ import annotations

POLICIES: tuple[str, ...] = ("argmax", "sample", "sharpen")
#: LfODBN's ``cpt_state_weights`` values, for the commands' and the node's choices without importing the model
#: (numba) for ``--help``; ``models/dbn.py`` CPT_STATE_WEIGHTS is the model's own list (a test holds them equal).
STATE_WEIGHTS: tuple[str, ...] = ("features", "bias")
DEFAULT_POLICY: tuple[str, float] = ("sharpen", 0.25)
DEFAULT_GRID_SPEC: str = "vacuum_blocked"
#: Per expert, the spec ``lfo experiment closed-loop`` drives with on the grid ("*": every other expert), as
#: :func:`lfo_learner.learning.spec_choice.choose_specs` chose it on development maps (``lfo experiment
#: controller --feature-spec default,vacuum_blocked,vacuum_frontier,vacuum_blocked_frontier,vacuum_blocked_size
#: --seeds 0-5``; docs/feature_cpts.md, "Which spec each behaviour drives with").
DEFAULT_GRID_SPECS: dict[str, str] = {"*": DEFAULT_GRID_SPEC, "zz": "vacuum_blocked_size", "exp": "vacuum_frontier"}
#: Per expert, the LfODBN ``cpt_state_weights`` a driving model is fitted with on the grid ("*": every other
#: expert): "bias" (each hidden state's emission row a bias per action, the perception's weights shared by every
#: state) for STR, chosen with the specs by the same command with ``--cpt-state-weights features,bias``
#: (docs/feature_cpts.md, "A bias per state"). Table 1 keeps the recommended "features".
DEFAULT_GRID_STATE_WEIGHTS: dict[str, str] = {"*": "features", "str": "bias"}

__all__ = ["DEFAULT_GRID_SPEC", "DEFAULT_GRID_SPECS", "DEFAULT_GRID_STATE_WEIGHTS", "DEFAULT_POLICY", "POLICIES",
           "STATE_WEIGHTS"]
