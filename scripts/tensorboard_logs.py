"""Scalars from the TensorBoard event files of one run (for plot.py, the benchmarks and the tests), and the
training scripts' methods.

The event files are read directly, record by record, instead of through TensorBoard's EventAccumulator,
whose pure-Python record reader and checksums make it several times slower on a sweep's logs
(scripts/bench_plot.py --reading). Each record's two checksums (masked CRC-32C of its length and of its data,
TFRecord's format) are checked as TensorBoard's record reader checks them, with the crc32c package's hardware
CRC; a bad one raises EventFileError, naming the file and the record's offset. The values and the purge of a
resumed run are the same as EventAccumulator's: tests/test_sweep_and_plot.py compares the two. Every script of
the project that reads event files (plot.py, bae_diagnostics.py, published_ppo.py, platforms.py, the
benchmarks and the tests) reads them through this module.
"""

import argparse
import ast
import os
import struct
import sys

import numpy as np
from crc32c import crc32c
from google.protobuf.message import DecodeError
from tensorboard.compat.proto import event_pb2

HEADER = struct.Struct("<QI")  # a record: uint64 length, uint32 checksum of it, data, uint32 checksum of the data
CHECKSUM = struct.Struct("<I")


class EventFileError(ValueError):
    """An event file whose record fails its checksum or does not parse."""


def masked_crc(crc):
    """TFRecord's mask of CRC-32C values (ints or a numpy array): rotated right by 15 bits plus a constant."""
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def event_records(path):
    """The serialised events of one event file, in order, the whole file checked against its checksums before
    the first is returned. A record cut short at the end (a writer killed mid-record) ends the file, as it does
    for TensorBoard; a record whose length or data fails its checksum raises EventFileError."""
    with open(path, "rb") as f:
        data = f.read()
    offsets, records, length_crcs = [], [], {}  # the records' lengths repeat: each length's checksum once
    offset, end = 0, len(data)
    while offset + HEADER.size <= end:
        length_bytes = data[offset : offset + 8]
        length, length_crc = HEADER.unpack_from(data, offset)
        if length_crcs.get(length_bytes) != length_crc:
            if masked_crc(crc32c(length_bytes)) != length_crc:
                raise EventFileError(f"{path}: the record at byte {offset} fails its length checksum (a damaged file)")
            length_crcs[length_bytes] = length_crc
        start = offset + HEADER.size
        if start + length + CHECKSUM.size > end:
            break
        offsets.append(offset)
        records.append(data[start : start + length])
        offset = start + length + CHECKSUM.size
    if records:  # each record's data checksum, compared all at once
        stored_at = np.array(offsets) + HEADER.size + np.array([len(r) for r in records])
        raw = np.frombuffer(data, np.uint8)[stored_at[:, None] + np.arange(4)].astype(np.uint64)
        stored = raw[:, 0] | raw[:, 1] << 8 | raw[:, 2] << 16 | raw[:, 3] << 24
        computed = masked_crc(np.array([crc32c(r) for r in records], np.uint64))
        bad = np.flatnonzero(computed != stored)
        if len(bad):
            raise EventFileError(
                f"{path}: the record at byte {offsets[bad[0]]} fails its data checksum (a damaged file)"
            )
    return records


def parse_event(event, record, path):
    """The record parsed into the Event message event (reused: cheaper than a new message per record)."""
    try:
        event.ParseFromString(record)
    except DecodeError:
        raise EventFileError(f"{path} is not a readable TensorBoard event file") from None


def opened_at(path):
    """When an event file's writer opened it: the wall time of its first event (the file_version every writer
    writes first); inf for a file without a whole first record (event_records says what is wrong with it)."""
    with open(path, "rb") as f:
        header = f.read(HEADER.size)
        if len(header) < HEADER.size or masked_crc(crc32c(header[:8])) != HEADER.unpack(header)[1]:
            return float("inf")
        record = f.read(HEADER.unpack(header)[0])
    try:
        return event_pb2.Event.FromString(record).wall_time
    except Exception:  # cut short
        return float("inf")


def read_scalars(run_path, wall_time=False, tags=None):
    """{tag: [(step, value), ...]} from the event files under run_path, as TensorBoard loads them; (step,
    value, wall_time) with wall_time; only the given tags when tags is not None.

    A resumed run's events logged after its checkpoint are dropped: the scripts open their writer with
    purge_step, which writes a SessionLog START event at that step, and, as TensorBoard does for event
    files of version 2, every event seen before it with a step at or past that step is dropped. The files are
    read in the order their writers opened them (opened_at), whatever their names: TensorBoard sorts the names
    (events.out.tfevents.<time>.<host>.<pid>.<counter>) as text, which puts a later writer of the same second and
    process first once its counter has one more digit (".10" before ".9"). The training scripts make one writer
    per process, and each start or resume of a run is a new process, so a run's names also sort in the order
    of writing; the reader does not depend on it (tests/test_plot_statistics.py names files against it)."""
    names = [n for n in os.listdir(run_path) if "tfevents" in n and os.path.isfile(os.path.join(run_path, n))]
    names.sort(key=lambda name: (opened_at(os.path.join(run_path, name)), name))
    scalars = {}
    start_status, event = event_pb2.SessionLog.START, event_pb2.Event()  # one message, parsed into again and again
    for name in names:
        path = os.path.join(run_path, name)
        for record in event_records(path):
            parse_event(event, record, path)
            kind = event.WhichOneof("what")
            if kind == "summary":
                step = event.step
                for value in event.summary.value:
                    if value.WhichOneof("value") == "simple_value" and (tags is None or value.tag in tags):
                        entry = (step, value.simple_value, event.wall_time) if wall_time else (step, value.simple_value)
                        scalars.setdefault(value.tag, []).append(entry)
            elif kind == "session_log" and event.session_log.status == start_status:
                scalars = {tag: [e for e in events if e[0] < event.step] for tag, events in scalars.items()}
    return {tag: events for tag, events in scalars.items() if events}


def read_texts(run_path, tag):
    """[(step, text), ...] of the text summaries `tag` (SummaryWriter.add_text) under run_path, files in the order
    read_scalars reads them; no purge applied (a text is logged once per start)."""
    names = [n for n in os.listdir(run_path) if "tfevents" in n and os.path.isfile(os.path.join(run_path, n))]
    names.sort(key=lambda name: (opened_at(os.path.join(run_path, name)), name))
    texts, event = [], event_pb2.Event()
    for name in names:
        path = os.path.join(run_path, name)
        for record in event_records(path):
            parse_event(event, record, path)
            for value in event.summary.value if event.WhichOneof("what") == "summary" else []:
                if value.tag == f"{tag}/text_summary":
                    texts.append((event.step, value.tensor.string_val[0].decode()))
    return texts


def training_methods():
    """The training scripts' METHODS (tests/test_twins.py keeps both the same), read from the source of
    ppo_continuous_bae.py: no torch to import for a figure or a --help."""
    with open(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "ppo_continuous_bae.py")) as f:
        assigned = {
            getattr(n.targets[0], "id", None): n.value for n in ast.parse(f.read()).body if isinstance(n, ast.Assign)
        }
    return ast.literal_eval(assigned["METHODS"])


def last_update_step(run_path):
    """The step of a run's last logged update (losses/value_loss), 0 before its first."""
    return max(
        (step for step, _ in read_scalars(run_path, tags={"losses/value_loss"}).get("losses/value_loss", [])), default=0
    )


def main():
    p = argparse.ArgumentParser(description="The step of a run folder's last logged update (for shell scripts).")
    p.add_argument("run", help="a run folder")
    args = p.parse_args()
    try:
        print(last_update_step(args.run))
    except (ValueError, OSError) as e:
        p.exit(2, f"tensorboard_logs.py: error: {e}\n")


if __name__ == "__main__":
    sys.exit(main())
