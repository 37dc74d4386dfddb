"""A run folder -> one TensorBoard run, `<logdir>/<sweep>/<run_id>/`, rewritten whole on every export.

Event files only grow, so an export removes that run's old event files and writes one new file: the
curves of the record (step = epoch, wall time = the record's own timestamps), the config and the tags
as text, and an HParams summary (the flattened config beside the final validation and test numbers),
so TensorBoard's HPARAMS tab compares the runs. Scalars are TensorBoard's plain float32 values: its
default (fast) loader skips float64 scalars altogether, so a value TensorBoard serves is the run
folder's rounded to float32. Only event files are removed,
and never inside a run folder: a `--tensorboard` folder that is the runs root itself is refused.
"""

from __future__ import annotations

from pathlib import Path

from luseg.atomic import read_text
from luseg.errors import LusegError
from luseg.track.record import RunRecord

INSTALL_HINT = "pip install -c constraints.txt -e '.[track]'"
EVENT_GLOB = "events.out.tfevents.*"
# The final numbers shown beside the config in the HPARAMS tab, where the run has them.
HPARAM_METRICS = ("val/mIoU", "val/mF1", "eval/test/mIoU", "eval/test/mF1")


class TensorboardExport:
    """Writes run records as TensorBoard runs under `logdir` (module docstring)."""

    def __init__(self, logdir: str | Path) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            raise LusegError(f"TensorBoard is not installed ({INSTALL_HINT})") from None
        self.writer_class = SummaryWriter
        self.logdir = Path(logdir)

    def folder(self, record: RunRecord) -> Path:
        return self.logdir / record.sweep / record.run_id

    def export(self, record: RunRecord) -> Path:
        """Rewrite the event file of `record`'s run; its folder."""
        folder = self.folder(record)
        if (folder / "config.yaml").exists() or folder.resolve() == record.path.resolve():
            raise LusegError(f"--tensorboard {self.logdir}: it would write into the run folder {folder}")
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.glob(EVENT_GLOB):
            old.unlink()
        writer = self.writer_class(log_dir=str(folder))
        try:
            for key, points in sorted(record.metrics.items()):
                for p in points:
                    writer.add_scalar(key, p.value, p.step, walltime=p.timestamp / 1000)
            writer.add_text("config", _code(read_text(record.path / "config.yaml")), 0)
            writer.add_text("tags", _code("\n".join(f"{k}: {v}" for k, v in sorted(record.tags.items()))), 0)
            self._hparams(writer, record)
        finally:
            writer.close()
        return folder

    def _hparams(self, writer: object, record: RunRecord) -> None:
        from torch.utils.tensorboard.summary import hparams

        final = {k: record.metrics[k][-1].value for k in HPARAM_METRICS if record.metrics.get(k)}
        if not final:  # the HParams plugin shows a run only with a metric
            return
        shown = {**record.params, **{f"tag.{k}": v for k, v in record.tags.items()}}
        file_writer = writer._get_file_writer()  # add_hparams would write into a new sub-run folder
        for summary in hparams(shown, final):
            file_writer.add_summary(summary, walltime=record.start_ms / 1000)


def _code(text: str) -> str:
    """Markdown: TensorBoard renders text summaries as Markdown, so YAML goes in a code block."""
    return "\n".join("    " + line for line in text.splitlines())
