"""Scalars from the TensorBoard event files of one run (for plot.py, the benchmarks and the tests)."""

import logging

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def read_scalars(run_path, wall_time=False):
    """{tag: [(step, value), ...]} from the event files under run_path; (step, value, wall_time) with wall_time.

    A resumed run's events logged after its checkpoint are dropped (the scripts open their writer with
    purge_step); TensorBoard's warning that it purged them is silenced here, as it is expected."""
    logger = logging.getLogger("tensorboard")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        accumulator = EventAccumulator(run_path, size_guidance={"scalars": 0})
        accumulator.Reload()
    finally:
        logger.setLevel(level)
    return {tag: [(e.step, e.value, e.wall_time) if wall_time else (e.step, e.value) for e in accumulator.Scalars(tag)]
            for tag in accumulator.Tags()["scalars"]}
