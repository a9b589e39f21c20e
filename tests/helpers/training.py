"""Options of a few-second training run."""

from pathlib import Path


def tiny_train_options(tmp_path: Path, root: Path, **overrides):
    """TrainOptions of a few-second CPU run on the tiny preset and dataset, into tmp_path."""
    from smolmamba_cli.training.train import TrainOptions

    base = dict(
        mixer="attention",
        seed=0,
        steps=20,
        batch_size=8,
        preset="tiny",
        dataset=str(root),
        output=tmp_path / "out",
        db=str(tmp_path / "r.db"),
    )
    return TrainOptions(**{**base, **overrides})
