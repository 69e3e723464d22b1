"""``python -m lfo_learner.viz_layout``: rewrite the shipped layout file from :func:`build_layout`."""

from lfo_learner.viz_layout import LAYOUT_FILE, layout_text

LAYOUT_FILE.write_text(layout_text())
print(f"wrote {LAYOUT_FILE}")
