"""Importers of other robot-data formats into the episode store, and the LeRobot exporter.

    libero_hdf5.import_libero_hdf5(files, out)     LIBERO's official robomimic-layout HDF5 demos
    lerobot_import.import_lerobot(folder, out)     a LeRobot v3.0 dataset folder (images or MP4)
    lerobot_export.export_lerobot(store, out)      a store as a LeRobot v3.0 dataset folder

Bad input raises ``InputError`` naming the file and the key, and leaves no output.
"""

from vivla.data.io.common import InputError

__all__ = ["InputError"]
