"""``simulate`` as one job: the built-in world written as a KITTI tracking or a nuScenes dataset."""

from __future__ import annotations

from pathlib import Path

from ssda_core.sim.world import SimConfig, write_dataset


def simulate_dataset(out: str | Path, fmt: str, sequences: int, config: SimConfig, seed: int = 0,
                     overwrite: bool = False, on_frame=None) -> None:
    """``ssda-viz simulate``: a simulated world written as a dataset every command reads.

    Args:
        out: the folder written (atomically; ``overwrite`` replaces only a world ssda wrote).
        fmt: "kitti" (the KITTI tracking layout, :func:`~ssda_core.sim.world.write_dataset`) or
            "nuscenes" (a v1.0-mini dataset the devkit opens,
            :func:`~ssda_core.sim.nuscenes_format.write_nuscenes_dataset`; its scene limit is
            checked before any work).
        sequences: how many sequences.
        config: what each simulates.
        seed: the world's seed (the same seed, the same bytes).
        overwrite: replace ``out`` if ssda wrote it.
        on_frame: called once per simulated frame.

    Example:
        >>> import tempfile
        >>> from ssda_core.data import open_dataset
        >>> from ssda_core.sim import SimConfig
        >>> out = tempfile.mkdtemp() + "/world"
        >>> simulate_dataset(out, "kitti", 2, SimConfig(frames=2, actors=2))
        >>> open_dataset(out).sequence_ids
        (0, 1)
    """
    if fmt == "nuscenes":
        from ssda_core.sim.nuscenes_format import scene_names, write_nuscenes_dataset

        scene_names(sequences)
        write_nuscenes_dataset(out, sequences, config, seed, overwrite, on_frame=on_frame)
    else:
        write_dataset(out, sequences, config, seed, overwrite, on_frame=on_frame)
