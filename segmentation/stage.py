"""The ``segmentation`` stage's options: what a job's ``stages.segmentation`` may set.

The pipeline segments the images the frames stage selected (the sharpest shot of each burst,
the keyframes of a video; CONTRACTS.md) with :func:`segmentation.segment.segment`; these options
are its :class:`~segmentation.segment.SegmentConfig` and how the Ray executor splits the work.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from segmentation.segment import SegmentConfig


class SegmentationOptions(SegmentConfig):
    """Options of the segmentation stage (``stages.segmentation`` in the job YAML)."""

    images_per_task: Annotated[int, Field(ge=1)] = 16
    """On the Ray executor, images per Ray task (each loads the model once; a GPU node takes one where
    the cluster has GPUs). The outputs do not depend on it."""
