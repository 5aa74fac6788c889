import logging

from vivla.training.checkpoint import CheckpointError
from vivla.training.loop import run_steps


class Counter:
    """A trainer whose state is its step; a checkpoint is a file holding it."""

    def __init__(self, fingerprint="a"):
        self.step, self.fingerprint, self.saved = 0, fingerprint, []

    def save(self, folder):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "state").write_text(f"{self.fingerprint} {self.step}")
        self.saved.append(self.step)

    def load(self, folder):
        fp, step = (folder / "state").read_text().split()
        if fp != self.fingerprint:
            raise CheckpointError("another configuration")
        self.step = int(step)

    def train_step(self):
        self.step += 1
        return {"loss": float(self.step)}


class Tracker:
    def __init__(self):
        self.logged = []

    def log_metrics(self, metrics, step):
        self.logged.append((step, metrics))


def run(trainer, ckpt, steps=50, tracker=None):
    return run_steps("train", trainer, trainer.train_step, steps, log_every=10,
                     checkpoint_every=20, ckpt=ckpt, postfix=lambda m: f"loss {m['loss']:.0f}",
                     tracker=tracker)


def test_steps_log_checkpoint_and_average_the_last_window(tmp_path, caplog):
    trainer, tracker = Counter(), Tracker()
    with caplog.at_level(logging.INFO, logger="vivla.training.loop"):
        out = run(trainer, tmp_path / "ck", tracker=tracker)
    assert trainer.step == 50 and trainer.saved == [20, 40]  # never at the final step
    assert [s for s, _ in tracker.logged] == [10, 20, 30, 40, 50]
    assert tracker.logged[0][1] == {"train/loss": 10.0}
    assert out["final_window_mean"] == {"loss": sum(range(31, 51)) / 20}
    assert out["resumed_from_step"] == 0
    assert "train step 30/50: loss 30" in caplog.text  # timestamped log lines, not only tqdm


def test_resumes_from_its_own_checkpoint_and_discards_another_configurations(tmp_path):
    first = Counter()
    run(first, tmp_path / "ck", steps=30)  # stopped after its step-20 checkpoint
    again = Counter()
    out = run(again, tmp_path / "ck")
    assert out["resumed_from_step"] == 20 and again.step == 50
    other = Counter(fingerprint="b")
    out = run(other, tmp_path / "ck", steps=10)
    assert out["resumed_from_step"] == 0 and other.step == 10
    assert not (tmp_path / "ck").exists()  # the foreign state was removed, nothing saved since
