"""The segmenter interface: a cloud with every label OTHER in, the same points labelled out.

A learned model drops in by implementing ``Segmenter.segment``; the pipeline depends on nothing else.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

from perception.types import LabelledCloud


@runtime_checkable
class Segmenter(Protocol):
    """Assigns a Label and an instance id to every point; keeps points, colours and order unchanged."""

    def segment(self, cloud: LabelledCloud) -> LabelledCloud: ...
