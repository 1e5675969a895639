"""Validation of the pre-training objectives on held-out scenes (the paper's appendix table): ``ego2map eval``."""

from ego2map.evaluate.figures import plot_retrievals
from ego2map.evaluate.metrics import mean_absolute_error, retrieval_accuracy, retrieval_top1
from ego2map.evaluate.report import (
    METRICS,
    checkpoint_file,
    evaluate_checkpoint,
    format_table,
    to_markdown,
    train_mean_explorable,
    write_report,
)

__all__ = ["METRICS", "checkpoint_file", "evaluate_checkpoint", "format_table", "mean_absolute_error",
           "plot_retrievals", "retrieval_accuracy", "retrieval_top1", "to_markdown", "train_mean_explorable",
           "write_report"]
