"""The segmenters a user can choose by name (``--segmenter``), for either sensor path."""
from __future__ import annotations

from harvest.perception.segmentation import Segmenter

#: Names accepted by ``--segmenter`` and ``PipelineConfig.segmenter``.
SEGMENTERS = ("colour", "learned")
#: The default: the one `harvest bench perception` measures better on the randomised sensor domain.
DEFAULT_SEGMENTER = "learned"


def make_segmenter(name: str = DEFAULT_SEGMENTER, stereo: bool = False) -> Segmenter:
    """A segmenter by name, tuned for stereo depth when ``stereo``; ValueError for an unknown name and
    ``ModelError`` when the learned model cannot be loaded."""
    if name == "colour":
        from harvest.perception.colour_segmenter import ColourSegmenter, ColourSegmenterConfig

        return ColourSegmenter(ColourSegmenterConfig.for_stereo() if stereo else ColourSegmenterConfig())
    if name == "learned":
        from harvest.perception.learned_segmenter import LearnedSegmenter, LearnedSegmenterConfig

        return LearnedSegmenter(LearnedSegmenterConfig.for_stereo() if stereo else LearnedSegmenterConfig())
    raise ValueError(f"unknown segmenter {name!r}; choose from {', '.join(SEGMENTERS)}")
