"""``simulate`` as one job: the built-in world written as a KITTI tracking or a nuScenes dataset."""

from __future__ import annotations

from pathlib import Path

from ssda_core.sim.world import SimConfig, write_dataset


def simulate_dataset(out: str | Path, fmt: str, sequences: int, config: SimConfig, seed: int = 0,
                     overwrite: bool = False, on_frame=None) -> None:
    """Write ``sequences`` simulated sequences to ``out``: ``fmt`` "kitti" (the KITTI tracking
    layout, :func:`~ssda_core.sim.world.write_dataset`) or "nuscenes" (a v1.0-mini dataset the
    devkit opens, :func:`~ssda_core.sim.nuscenes_format.write_nuscenes_dataset`; its scene limit
    checked before any work). ``on_frame``: called per simulated frame."""
    if fmt == "nuscenes":
        from ssda_core.sim.nuscenes_format import scene_names, write_nuscenes_dataset

        scene_names(sequences)
        write_nuscenes_dataset(out, sequences, config, seed, overwrite, on_frame=on_frame)
    else:
        write_dataset(out, sequences, config, seed, overwrite, on_frame=on_frame)
