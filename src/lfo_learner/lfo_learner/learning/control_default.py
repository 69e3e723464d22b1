"""The default controller of a learner that drives: one definition, light enough for ``lfo --help``.

(policy, temperature): the best of :data:`lfo_learner.learning.closed_loop.CANDIDATES` on the development maps
(:func:`~lfo_learner.learning.closed_loop.choose_policy`, ``lfo experiment controller`` on two seeded sets; the
README's "Choosing the controller" table), never on the test maps. With the recommended LfODBN (its history
init keeps repeats in one restart) sharpen at temperature 0.25 scored 0.50 on both sets, sample 0.46 and 0.35,
argmax 0.42 and 0.40. The learner node's ``control_policy``/``temperature`` and ``lfo experiment closed-loop``
default to it.
"""

from __future__ import annotations

DEFAULT_POLICY: tuple[str, float] = ("sharpen", 0.25)

__all__ = ["DEFAULT_POLICY"]
