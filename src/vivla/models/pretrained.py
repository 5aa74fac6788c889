"""What a pretrained model folder says about its inputs: its image processor's settings.

A pretrained backbone sees images normalised the way it was trained, so the normalisation
(and for Qwen2-VL the patch geometry) is read from the folder's ``preprocessor_config.json``
through transformers, never assumed. Local folders only: nothing is downloaded.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from transformers.image_processing_utils import ImageProcessingMixin


def image_processor_settings(folder: str | Path) -> dict[str, Any]:
    """The folder's image processor settings, with ``image_mean`` / ``image_std`` checked."""
    path = Path(folder) / "preprocessor_config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing; a pretrained folder must hold its image "
                                "processor (save_pretrained of the processor, as on the Hub)")
    settings, _ = ImageProcessingMixin.get_image_processor_dict(str(folder), local_files_only=True)
    for field in ("image_mean", "image_std"):
        value = settings.get(field)
        if (not isinstance(value, list | tuple) or len(value) != 3
                or not all(isinstance(v, int | float) for v in value)):
            raise ValueError(f"{path}: field {field!r} must be 3 numbers, got {value!r}")
    if any(v <= 0 for v in settings["image_std"]):
        raise ValueError(f"{path}: field 'image_std' must be positive, got {settings['image_std']}")
    return settings
