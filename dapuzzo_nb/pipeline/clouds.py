"""The folder of per-frame clouds that a sequence measurement writes (:mod:`dapuzzo_nb.pipeline.sequence`) and
the tracker's density refill reads (:func:`dapuzzo_nb.pipeline.track.track_session`, ``clouds=``).

One binary PLY per frame, ``frame_NNNNNN.ply`` (:func:`cloud_path`), and a manifest ``sequence.json``
(:data:`MANIFEST`) naming the session, its cameras and the measurement's options: a folder is never shared by
the clouds of two sessions or of two sets of options.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.fileio import write_text_atomic

MANIFEST = "sequence.json"
FORMAT = "dapuzzo_nb sequence clouds 1"
_CLOUD_RE = re.compile(r"^frame_(\d{6,})\.ply$")


def cloud_path(out_dir, frame: int) -> Path:
    """The cloud file of ``frame`` in ``out_dir`` (``frame_000012.ply``)."""
    return Path(out_dir) / f"frame_{int(frame):06d}.ply"


def cloud_frames(out_dir) -> list[int]:
    """The frames whose cloud file is in ``out_dir`` (complete files: they are written atomically)."""
    d = Path(out_dir)
    if not d.is_dir():
        return []
    return sorted(int(m.group(1)) for p in d.iterdir() if (m := _CLOUD_RE.match(p.name)))


def read_manifest(out_dir) -> dict | None:
    """The manifest of a clouds folder (None when there is none); InputError naming the file when it is not one."""
    p = Path(out_dir) / MANIFEST
    if not p.exists():
        return None
    try:
        m = json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"{p}: not a clouds manifest ({e})") from None
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        raise InputError(f"{p}: not a clouds manifest (format {m.get('format') if isinstance(m, dict) else m!r})")
    return m


def check_manifest(out_dir, manifest: dict) -> None:
    """Refuse (InputError naming the manifest and the field) a folder whose clouds are of another session, camera
    set or options; a folder that holds clouds but no manifest is refused too. Writes the manifest where there
    is none."""
    out_dir = Path(out_dir)
    p = out_dir / MANIFEST
    old = read_manifest(out_dir)
    if old is None:
        held = cloud_frames(out_dir)
        if held:
            raise InputError(
                f"{out_dir}: holds {len(held)} cloud file(s) (frame_{held[0]:06d}.ply ...) but no {MANIFEST}: clouds "
                "of unknown origin; give an empty folder"
            )
        out_dir.mkdir(parents=True, exist_ok=True)
        write_text_atomic(p, json.dumps(dict(manifest, format=FORMAT), indent=1, sort_keys=True) + "\n")
        return
    for key in sorted(set(manifest) | set(old)):
        if key == "format":
            continue
        if old.get(key) != manifest.get(key):
            raise InputError(
                f"{p}: the clouds in {out_dir} are of another run ({key} {old.get(key)!r}, this run "
                f"{manifest.get(key)!r}); give another folder"
            )


__all__ = ["MANIFEST", "check_manifest", "cloud_frames", "cloud_path", "read_manifest"]
