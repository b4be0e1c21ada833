"""The paper's detection metrics against LabelMe labels (tables, box plot, ``vinejax evaluate``)."""

from vinejax.evaluate.metrics import (
                                      JUNCTION_THRESHOLD_MM,
                                      TOMATO_THRESHOLD_MM,
                                      ImageEvaluation,
                                      Matching,
                                      Summary,
                                      evaluate_image,
                                      match_points,
                                      summarize,
)

__all__ = ["match_points", "evaluate_image", "summarize", "Matching",
           "ImageEvaluation", "Summary", "TOMATO_THRESHOLD_MM", "JUNCTION_THRESHOLD_MM"]
