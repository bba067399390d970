# TEMPORARY re-export: the lead deletes this module once every importer has moved
"""The former home of the uncertainty sets, now :mod:`.sets` (finite sets), :mod:`.boxes`
(boxes) and :mod:`.specs` (the spec grammar); import from those."""

from robust_options.envs.boxes import Box, box, box_from_dict, box_of, held_points, paper_box
from robust_options.envs.sets import (
    UncertaintySet,
    even_set,
    from_dict,
    from_values,
    grid,
    load,
    paper_set,
    sample,
)
from robust_options.envs.specs import (
    GRAMMAR,
    attack_box,
    box_from_spec,
    from_spec,
    inline_spec,
    is_box_spec,
    parse_box_spec,
    parse_spec,
    set_from_spec,
    sets_for,
)
from robust_options.envs.tasks import TruncatedNormal, Uniform

__all__ = [
    "GRAMMAR",
    "Box",
    "TruncatedNormal",
    "UncertaintySet",
    "Uniform",
    "attack_box",
    "box",
    "box_from_dict",
    "box_from_spec",
    "box_of",
    "even_set",
    "from_dict",
    "from_spec",
    "from_values",
    "grid",
    "held_points",
    "inline_spec",
    "is_box_spec",
    "load",
    "paper_box",
    "paper_set",
    "parse_box_spec",
    "parse_spec",
    "sample",
    "set_from_spec",
    "sets_for",
]
