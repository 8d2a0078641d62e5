"""Repairing a bag cut short (by SIGKILL, a power cut): a complete bag from its whole chunks.

:mod:`exo_afoftsmc.bags.reader` reads such a bag up to its last complete chunk;
:func:`repair_bag` rewrites those messages, byte for byte, into a complete bag (summary,
indexes, metadata.yaml) and keeps the damaged file beside it.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import yaml
from mcap.reader import SeekingReader

from exo_afoftsmc.bags.message_types import definition
from exo_afoftsmc.bags.reader import METADATA_FILE, BagContents, bag_contents
from exo_afoftsmc.bags.writer import DEFAULT_CHUNK_SIZE, open_writer
from exo_afoftsmc.base.errors import BagError

__all__ = ["DAMAGED_SUFFIX", "repair_bag"]

DAMAGED_SUFFIX = ".damaged"
_REPAIR_DIR = ".repairing"


def _embedded_metadata(mcap: Path) -> dict[str, Any] | None:
    """The rosbag2 metadata record of a complete MCAP file (what metadata.yaml holds)."""
    with open(mcap, "rb") as handle:
        for record in SeekingReader(handle).iter_metadata():
            if record.name == "rosbag2" and "serialized_metadata" in record.metadata:
                info = yaml.safe_load(record.metadata["serialized_metadata"])
                if isinstance(info, dict) and "topics_with_message_count" in info:
                    info["relative_file_paths"] = [mcap.name]
                    for entry in info.get("files") or []:
                        entry["path"] = mcap.name
                    return info
    return None


def _rewrite(contents: BagContents) -> tuple[Path, Path]:
    """Copies every readable message into a new complete bag beside the damaged file, keeps the
    damaged file as ``<file>.damaged``, moves the new MCAP file and metadata.yaml into the bag
    directory. Returns (new MCAP path, damaged copy)."""
    work = contents.root / _REPAIR_DIR
    shutil.rmtree(work, ignore_errors=True)
    target = work / contents.root.name
    writer = open_writer(target, "zstd" if contents.compression else "none", DEFAULT_CHUNK_SIZE)
    try:
        conns = {}
        for topic in contents.topics.values():
            if not topic.type_hash:
                raise BagError(topic.name, f"cannot repair: type '{topic.msgtype}' has no "
                                           "recorded hash and is not in the Jazzy typestore")
            conns[topic.name] = writer.add_connection(
                topic.name, topic.msgtype, msgdef=topic.schema or definition(topic.msgtype)[0],
                rihs01=topic.type_hash, offered_qos_profiles=topic.qos)
        for message in contents.messages():
            writer.write(conns[message.topic], message.t_ns, message.data)
        writer.close()
    except BaseException:
        writer.abort()
        shutil.rmtree(work, ignore_errors=True)
        raise
    final = contents.root / f"{contents.root.name}.mcap"
    damaged = _keep_damaged(contents.mcap)
    os.replace(target / f"{target.name}.mcap", final)
    if contents.mcap != final:
        contents.mcap.unlink()
    os.replace(target / METADATA_FILE, contents.root / METADATA_FILE)
    shutil.rmtree(work)
    return final, damaged


def _keep_damaged(original: Path) -> Path:
    damaged = original.with_name(original.name + DAMAGED_SUFFIX)
    n = 1
    while damaged.exists():
        damaged = original.with_name(f"{original.name}{DAMAGED_SUFFIX}.{n}")
        n += 1
    os.link(original, damaged)
    return damaged


def repair_bag(path: str | Path) -> dict[str, Any]:
    """Makes a bag cut short (no summary, no metadata.yaml, a partial last chunk) complete.

    Every message of the complete chunks is rewritten, in log-time order and byte for byte,
    into a new bag file ``<bag>.mcap`` with a new metadata.yaml; the damaged original is kept
    beside it as ``<file>.damaged``. A complete bag is left as it is (a missing metadata.yaml is
    written from the copy the MCAP file holds). Returns what was recovered.
    """
    contents = bag_contents(path, keep_open=True)
    try:
        contents.count_chunks()
        report: dict[str, Any] = {"path": str(contents.root), "file": str(contents.mcap),
                                  "was_complete": contents.complete, "damaged_copy": None,
                                  "bytes_dropped": 0 if contents.complete
                                  else contents.size - contents.good_end,
                                  "chunks_recovered": contents.chunk_count}
        rewrite = not contents.complete
        if contents.complete and not contents.has_metadata:
            metadata = _embedded_metadata(contents.mcap)
            rewrite = metadata is None
            if metadata is not None:
                text = yaml.safe_dump({"rosbag2_bagfile_information": metadata},
                                      sort_keys=False)
                (contents.root / METADATA_FILE).write_text(text, encoding="utf-8")
        if rewrite:
            final, damaged = _rewrite(contents)
            report.update(file=str(final), damaged_copy=str(damaged))
    finally:
        contents.close()
    if rewrite:
        contents = bag_contents(contents.root)
    report.update(message_count=contents.message_count, start_ns=contents.start_ns,
                  duration_ns=contents.end_ns - contents.start_ns,
                  topics={t.name: t.count for t in contents.topics.values()})
    return report
