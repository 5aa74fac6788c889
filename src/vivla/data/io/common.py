"""What the importers share: the input error, the inputs' fingerprint and the
write-through-the-store-writer loop."""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from vivla.config import sources_hash
from vivla.data.episode import Episode
from vivla.data.store import EpisodeStore, EpisodeStoreWriter, StoreError

log = logging.getLogger(__name__)


class InputError(StoreError):
    """An input file that cannot be imported; the message names the file and the key."""


def check_output(out: Path, overwrite: bool, inputs: Iterable[Path] = ()) -> None:
    """Refuse to replace an existing output (unless asked to) or to write over an input."""
    out = Path(out)
    for src in inputs:
        src = Path(src).resolve()
        if out.resolve() == src or out.resolve() in src.parents:
            raise InputError(f"{out}: output would overwrite the input {src}")
        if src.is_dir() and src in out.resolve().parents:
            raise InputError(f"{out}: output would be written inside the input folder {src}")
    if out.exists() and not overwrite:
        raise InputError(f"{out}: already exists (pass overwrite=True / --overwrite to replace it)")


def input_fingerprint(inputs: Iterable[Path], options: dict[str, Any]) -> str:
    """What an import is made from: every input file (path, size, modification time;
    a folder by the files under it), the import's options and the code that converts
    (the importers, the episode and the store). An interrupted import resumes only into
    a run with the same fingerprint."""
    digest = hashlib.sha256(json.dumps(options, sort_keys=True, default=str).encode())
    data = Path(__file__).parents[1]
    digest.update(sources_hash(sorted(Path(__file__).parent.glob("*.py")) + [
        data / "episode.py", data / "store.py", data / "schema.py"]).encode())
    for src in inputs:
        src = Path(src).resolve()
        for f in sorted(src.rglob("*")) if src.is_dir() else [src]:
            if f.is_file():
                st = f.stat()
                digest.update(f"{f}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return digest.hexdigest()[:16]


def write_episodes(episodes: Iterable[tuple[str, Callable[[], Episode]]], out: str | Path,
                   fps: float, robot_type: str | None, fingerprint: str,
                   resume: bool = True) -> EpisodeStore:
    """Add episodes through ``EpisodeStoreWriter`` and finalize the store atomically.

    ``episodes`` yields ``(key, load)`` pairs; ``load()`` is only called for a key
    the writer does not have yet, so a re-run of an interrupted import resumes
    from ``<out>.partial/`` without reading those episodes again (a partial folder
    of another ``fingerprint``, see ``input_fingerprint``, is started over). An error about
    the input (``InputError``, any ``StoreError`` or ``ValueError``) discards the
    partial folder, so bad input leaves nothing behind; any other exception
    (an interrupt, a full disk) keeps it for the resume.
    """
    writer = EpisodeStoreWriter(out, fps=fps, robot_type=robot_type, resume=resume,
                                fingerprint=fingerprint)
    try:
        skipped = 0
        for key, load in episodes:
            if writer.has(key):
                skipped += 1
                continue
            writer.add(load(), key)
        if skipped:
            log.info("%s: resumed, %d episodes were already written", out, skipped)
        return writer.finalize()
    except (StoreError, ValueError):
        writer.discard()
        raise
