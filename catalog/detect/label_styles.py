"""Label styles: which craters a detector is asked to report.

Which craters count is a convention of whoever labelled the data. The human LRO NAC labels this project trains on
skip faint, subdued craters that the synthetic sites' visible-truth rule counts (apparent depth / D >= 0.05, not
obliterated; ``catalog.detect.eval_sets.VisibleTruth``). Style "nac" (the default) reports what the NAC labellers
count; style "visible" also the faint craters that the visible-truth rule counts.
"""
from __future__ import annotations

#: the label styles, default first
LABEL_STYLES: tuple[str, ...] = ("nac", "visible")
