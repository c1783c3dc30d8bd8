"""nuScenes on-disk layout reader (real nuScenes and vobench's synthetic world; no devkit).

Layout (``ROOT`` is the folder given to :class:`NuScenes` / ``open_dataset``)::

    ROOT/<version>/scene.json sample.json sample_data.json ego_pose.json
                   calibrated_sensor.json sensor.json [log.json ...] [vobench_splits.json]
    ROOT/samples/<CHANNEL>/<logfile>__<CHANNEL>__<timestamp_us>.jpg     (2 Hz keyframes)
    ROOT/sweeps/<CHANNEL>/<logfile>__<CHANNEL>__<timestamp_us>.jpg      (frames in between)

``<version>`` is any sub-folder holding the tables (``v1.0-mini``, ``v1.0-trainval``,
``v1.0-test``, a synthetic ``v1.0-synth`` ...); pass ``version=`` when there are several, or
give the version folder itself as ``ROOT``. Each table is a JSON array of records (the real files
are ``json.dumps(rows, indent=0)``). Facts relied on (real schema):

* tokens: 32 lowercase hex characters; timestamps: int **microseconds** (converted to seconds,
  float64, ``us * 1e-6``); quaternions **w, x, y, z**.
* ``sensor``: ``token, channel, modality``; cameras have ``modality == "camera"``.
* ``calibrated_sensor``: ``token, sensor_token, translation (m), rotation (w,x,y,z),
  camera_intrinsic (3x3, px)``; it is ``T_vehicle_camera`` (vehicle/ego <- camera; camera axes x
  right, y down, z forward). One per sensor per scene; a stream whose calibration changes
  mid-scene is an error.
* ``ego_pose``: ``token, timestamp, rotation (w,x,y,z), translation (m)``: ``T_world_vehicle``
  at the frame time, one per ``sample_data``.
* ``sample_data``: ``token, sample_token, ego_pose_token, calibrated_sensor_token, timestamp,
  fileformat, is_key_frame, height, width, filename, prev, next``; ``prev``/``next`` are ``""``
  at the ends of a scene. There is **no** ``channel`` field: it comes from the sensor.
* ``sample``: ``token, timestamp, scene_token`` (others ignored). ``scene``: ``token, name,
  description``, optionally ``first_sample_token``, ``log_token``, ``nbr_samples``.

Walk per scene and camera: start at the camera's keyframe of the scene's first sample
(``first_sample_token``, else the scene's earliest sample; if that sample lacks the camera, the
camera's earliest keyframe in the scene), step back along ``prev`` while it stays in the scene
(real data: ``prev == ""`` there), then follow ``next`` until ``""``, stopping where the chain
leaves the scene (the record's sample belongs to another scene: the guard; ``vobench data check``
reports it). Every frame, keyframe or sweep, becomes a frame of the :class:`CameraStream` (~12 Hz).
Cameras are not index-aligned (dropped sweeps; different counts per camera): use
:func:`vobench.data.base.synchronise`.

Split file for synthetic (or custom) data: ``ROOT/<version>/vobench_splits.json``, a JSON object
mapping split name -> list of scene names, e.g. ``{"train": ["scene-0001"], "val": [...],
"test": [...]}`` (``_``-prefixed keys are comments). ``sequence_names(split)`` uses it for the
splits it names and the official devkit lists (``train val test mini_train mini_val train_detect
train_track``) otherwise; ``Sequence.split`` is the custom split naming the scene, else its
official split (``mini_*`` in a ``*mini*`` version), else None.

Memory: ``sample_data.json`` and ``ego_pose.json`` (about 2.6 M records each in v1.0-trainval)
are parsed record by record and only camera rows are kept, in numpy columns (tokens as ``S32``
sorted arrays looked up with ``searchsorted``), never as a list of dicts. Images are decoded only
when asked (:meth:`CameraStream.image`).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from vobench import geometry
from vobench.cameras import NUSCENES_CAMERAS
from vobench.data.base import CameraStream, Dataset, Sequence, read_image_size
from vobench.data.conditions import condition_from_description
from vobench.data.splits import OFFICIAL_SPLITS, check_disjoint, official_split_of, read_split_file
from vobench.errors import ConfigError, DataError, GeometryError
from vobench.trajectory import Trajectory

__all__ = [
    "NuScenes",
    "CAMERA_CHANNELS",
    "REQUIRED_TABLES",
    "SPLIT_FILE",
    "find_version_dirs",
    "iter_json_array",
    "read_table",
]

#: The six nuScenes cameras, clockwise from the front (the order streams are listed in).
CAMERA_CHANNELS = NUSCENES_CAMERAS
#: Tables the reader needs.
REQUIRED_TABLES = ("scene", "sample", "sample_data", "ego_pose", "calibrated_sensor", "sensor")
#: Optional split file name inside the version folder.
SPLIT_FILE = "vobench_splits.json"

_WS = re.compile(r"[ \t\n\r]*")
_CHUNK_ROWS = 65536
_MISSING = -1   # reference is "" (end of chain / absent)
_DANGLING = -2  # reference names a token that is not in the table


def find_version_dirs(root) -> list:
    """Sub-folders of ``root`` that hold nuScenes JSON tables (``scene.json``), sorted by name."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(d for d in root.iterdir() if d.is_dir() and (d / "scene.json").is_file())


# ---------------------------------------------------------------------------------------- JSON
def iter_json_array(path, chunk_chars: int = 1 << 24):
    """Yield the records of a JSON array file one by one, holding at most ~``chunk_chars`` of text.

    Used for the multi-GB tables so that no list of millions of dicts is ever built.

    Raises:
        DataError: not a JSON array of objects, or invalid JSON (names the file, record and offset).
    """
    path = Path(path)
    decoder = json.JSONDecoder()
    with open(path, encoding="utf-8") as fh:
        buf, offset, eof = fh.read(chunk_chars), 0, False
        pos = _WS.match(buf, 0).end()
        if buf[pos:pos + 1] != "[":
            raise DataError(f"{path}: expected a JSON array of records ('[' at the start)")
        pos += 1
        state, index = "first", 0  # first -> value/end; after -> comma/end; value -> value

        def refill(pos):
            nonlocal buf, offset, eof
            more = fh.read(chunk_chars)
            eof = not more
            offset += pos
            buf = buf[pos:] + more
            return 0

        while True:
            pos = _WS.match(buf, pos).end()
            if pos >= len(buf):
                if eof:
                    raise DataError(f"{path}: unexpected end of file after record {index} (truncated JSON)")
                pos = refill(pos)
                continue
            c = buf[pos]
            if c == "]" and state != "value":
                return
            if state == "after":
                if c != ",":
                    raise DataError(f"{path}: expected ',' or ']' after record {index} at char {offset + pos}")
                pos += 1
                state = "value"
                continue
            if c != "{":
                raise DataError(f"{path}: record {index} at char {offset + pos} is not a JSON object")
            try:
                obj, end = decoder.raw_decode(buf, pos)
            except json.JSONDecodeError as exc:
                if eof:
                    raise DataError(f"{path}: invalid JSON in record {index} at char {offset + exc.pos} "
                                    f"({exc.msg})") from None
                pos = refill(pos)
                continue
            yield obj
            index += 1
            pos, state = end, "after"


def read_table(path) -> list:
    """A small table as a list of dicts (``json.load``); DataError naming the file on bad JSON."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as fh:
            rows = json.load(fh)
    except FileNotFoundError:
        raise DataError(f"{path}: table not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: invalid JSON ({exc})") from None
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise DataError(f"{path}: expected a JSON array of records")
    return rows


class _Columns:
    """Append rows (tuples) and get numpy columns; rows are flushed to arrays every 64k rows."""

    def __init__(self, dtypes):
        self.dtypes = dtypes
        self.rows = []
        self.chunks = []

    def append(self, row):
        self.rows.append(row)
        if len(self.rows) >= _CHUNK_ROWS:
            self._flush()

    def _flush(self):
        if self.rows:
            cols = list(zip(*self.rows))
            self.chunks.append([_as_array(c, d) for c, d in zip(cols, self.dtypes)])
            self.rows = []

    def finish(self):
        self._flush()
        if not self.chunks:
            return [_as_array([], d) for d in self.dtypes]
        return [np.concatenate([ch[k] for ch in self.chunks]) for k in range(len(self.dtypes))]


def _as_array(values, d):
    if d in ("3f8", "4f8"):
        return np.asarray(values, dtype=np.float64).reshape(len(values), int(d[0]))
    if d == "S":
        try:
            return np.array(values, dtype="S")
        except UnicodeEncodeError:  # non-ASCII file names: keep Python strings
            return np.array(values, dtype=object)
    return np.array(values, dtype=d)


def _tok(x) -> str:
    return x.decode("ascii") if isinstance(x, bytes) else str(x)


def _lookup(sorted_tokens: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Positions of ``queries`` in ``sorted_tokens`` (bytes), ``-1`` for ``b""``, ``-2`` when absent."""
    out = np.full(len(queries), _DANGLING, dtype=np.int64)
    if len(sorted_tokens):
        pos = np.clip(np.searchsorted(sorted_tokens, queries), 0, len(sorted_tokens) - 1)
        found = sorted_tokens[pos] == queries
        out[found] = pos[found]
    out[queries == b""] = _MISSING
    return out


def _quat(record, key, where):
    q = record.get(key)
    if not isinstance(q, list) or len(q) != 4:
        raise DataError(f"{where}: {key} must be a list of 4 numbers (quaternion w, x, y, z), got {q!r}")
    return q


def _vec3(record, key, where):
    t = record.get(key)
    if not isinstance(t, list) or len(t) != 3:
        raise DataError(f"{where}: {key} must be a list of 3 numbers (metres), got {t!r}")
    return t


#: largest translation component accepted (m); beyond it float64 pose arithmetic loses all precision
MAX_TRANSLATION = 1e9
#: a stored quaternion's norm may differ from 1 by at most this much (a bad quaternion otherwise)
QUAT_NORM_TOLERANCE = 1e-2


def _number_list(value, n):
    if not isinstance(value, list) or len(value) != n:
        return None
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        return None
    return np.asarray(value, dtype=np.float64)


def _pose_problem(record, where) -> str | None:
    """What is wrong with a record's ``translation`` (3 finite numbers, metres, |x| <= 1e9) and
    ``rotation`` (a unit quaternion w, x, y, z), or None."""
    t = _number_list(record.get("translation"), 3)
    if t is None:
        return f"{where}: translation must be a list of 3 numbers (metres), got {record.get('translation')!r}"
    if not np.all(np.isfinite(t)):
        return f"{where}: translation {record.get('translation')!r} is not finite"
    if np.any(np.abs(t) > MAX_TRANSLATION):
        return f"{where}: translation {record.get('translation')!r} is out of range (|x| <= {MAX_TRANSLATION:g} m)"
    q = _number_list(record.get("rotation"), 4)
    if q is None:
        return f"{where}: rotation must be a list of 4 numbers (quaternion w, x, y, z), got {record.get('rotation')!r}"
    if not np.all(np.isfinite(q)) or np.any(np.abs(q) > 1e3):
        return f"{where}: rotation {record.get('rotation')!r} is not a finite unit quaternion"
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        return f"{where}: rotation {record.get('rotation')!r} is not a unit quaternion (norm {norm:.6g})"
    return None


# ---------------------------------------------------------------------------------------- reader
class NuScenes(Dataset):
    """A nuScenes-layout folder (real or synthetic); see the module docstring.

    Opening reads every table once and builds vectorised indices; :meth:`sequence` walks one
    scene's camera chains (milliseconds); images are decoded only on demand.

    Args:
        root: the dataset root (holding ``<version>/``, ``samples/``, ``sweeps/``) or the version
            folder itself.
        version: version folder name when ``root`` holds several.

    Attributes:
        problems: reference problems found while indexing (dangling tokens, duplicate tokens), one
            line each; :meth:`sequence` raises :class:`DataError` when it meets one of them in
            the scene it reads, ``vobench data check`` lists them all.
    """

    kind = "nuscenes"
    checks_frames = True

    def __init__(self, root, version: str | None = None):
        root = Path(root)
        if (root / "scene.json").is_file() and version in (None, root.name):
            self.version_dir = root
            self.root = root.parent
        else:
            self.root = root
            if not root.is_dir():
                raise DataError(f"{root}: dataset folder not found")
            if version is not None:
                self.version_dir = root / version
                if not self.version_dir.is_dir():
                    found = ", ".join(d.name for d in find_version_dirs(root)) or "none"
                    raise DataError(f"{self.version_dir}: version folder not found (version folders here: {found})")
            else:
                dirs = find_version_dirs(root)
                if not dirs:
                    raise DataError(f"{root}: no nuScenes version folder (a sub-folder holding scene.json)")
                if len(dirs) > 1:
                    raise DataError(f"{root}: several version folders ({', '.join(d.name for d in dirs)}); "
                                    f"choose one with version=... (--version)")
                self.version_dir = dirs[0]
        self.version = self.version_dir.name
        missing = [f"{t}.json" for t in REQUIRED_TABLES if not (self.version_dir / f"{t}.json").is_file()]
        if missing:
            raise DataError(f"{self.version_dir}: missing table(s) {', '.join(missing)}")
        self.problems: list = []
        self._load()
        split_path = self.version_dir / SPLIT_FILE
        self.custom_splits = read_split_file(split_path) if split_path.is_file() else {}
        # A split file may override only some of train/val/test; the official lists fill the
        # rest, so the merged view (restricted to this version's scenes) must stay disjoint too.
        present = set(self._scene_index)
        check_disjoint({split: [n for n in self.custom_splits.get(split, OFFICIAL_SPLITS[split]) if n in present]
                        for split in ("train", "val", "test")},
                       where=split_path if self.custom_splits else self.version_dir)

    # ------------------------------------------------------------------ indexing
    def _table(self, name):
        return self.version_dir / f"{name}.json"

    def _load(self):
        vd = self._table
        # --- sensors and calibrations (small)
        sensors = {}
        for k, r in enumerate(read_table(vd("sensor"))):
            if "token" not in r or "channel" not in r:
                raise DataError(f"{vd('sensor')}: record {k} lacks token/channel")
            if r["token"] in sensors:
                self.problems.append(f"{vd('sensor')}: record {k}: duplicate token {r['token']}")
            sensors[r["token"]] = (r["channel"], r.get("modality", ""))
        self._sensor_channels = {ch: mod for ch, mod in sensors.values()}
        cams = [ch for ch in CAMERA_CHANNELS if self._sensor_channels.get(ch) == "camera"]
        cams += sorted(ch for ch, mod in self._sensor_channels.items() if mod == "camera" and ch not in cams)
        self.camera_channels = tuple(cams)
        channel_index = {ch: k for k, ch in enumerate(self.camera_channels)}

        self._calib = {}          # cs token -> (channel, record) for cameras
        self._cs_channel = {}     # cs token -> channel (any modality)
        self._bad_cs = {}         # cs token -> its problem (duplicate token, bad pose)
        for k, r in enumerate(read_table(vd("calibrated_sensor"))):
            tok = r.get("token")
            if tok in self._cs_channel:
                msg = f"{vd('calibrated_sensor')}: record {k}: duplicate token {tok}"
                self.problems.append(msg)
                self._bad_cs.setdefault(tok, msg)
                continue
            sensor = sensors.get(r.get("sensor_token"))
            if sensor is None:
                self.problems.append(f"{vd('calibrated_sensor')}: record {tok}: sensor_token "
                                     f"{r.get('sensor_token')!r} not found in sensor.json")
                continue
            self._cs_channel[tok] = sensor[0]
            if sensor[1] == "camera":
                self._calib[tok] = (sensor[0], r)
                msg = _pose_problem(r, f"{vd('calibrated_sensor')}: record {k} (token {tok})")
                if msg is not None:
                    self.problems.append(msg)
                    self._bad_cs.setdefault(tok, msg)

        # --- scenes and samples (small: 850 / 34k rows in trainval)
        self._scenes = read_table(vd("scene"))
        self._scene_index = {}
        for k, r in enumerate(self._scenes):
            for key in ("token", "name"):
                if key not in r:
                    raise DataError(f"{vd('scene')}: record {k} lacks {key!r}")
            if r["name"] in self._scene_index:
                self.problems.append(f"{vd('scene')}: duplicate scene name {r['name']!r}")
                continue
            self._scene_index[r["name"]] = k
        scene_tok = {}
        for k, r in enumerate(self._scenes):
            if r["token"] in scene_tok:
                self.problems.append(f"{vd('scene')}: record {k}: duplicate token {r['token']} "
                                     f"(also record {scene_tok[r['token']]})")
                continue
            scene_tok[r["token"]] = k
        samples = read_table(vd("sample"))
        s_tok = np.array([r.get("token", "") for r in samples], dtype="S")
        order = np.argsort(s_tok, kind="stable")
        self._sample_tokens = s_tok[order]
        for i in np.flatnonzero(self._sample_tokens[1:] == self._sample_tokens[:-1]):
            self.problems.append(f"{vd('sample')}: record {order[i + 1]}: duplicate token "
                                 f"{_tok(self._sample_tokens[i])} (also record {order[i]})")
        self._sample_time = np.array([int(samples[i].get("timestamp", 0)) for i in order], dtype=np.int64)
        self._sample_scene = np.array([scene_tok.get(samples[i].get("scene_token"), _DANGLING) for i in order],
                                      dtype=np.int64)
        for i in np.flatnonzero(self._sample_scene == _DANGLING):
            self.problems.append(f"{vd('sample')}: record {_tok(self._sample_tokens[i])}: scene_token "
                                 f"{samples[order[i]].get('scene_token')!r} not found in scene.json")
        self._scene_problems = {}  # scene index -> its record's problem
        for k, r in enumerate(self._scenes):
            first = r.get("first_sample_token")
            if first and _lookup(self._sample_tokens, np.array([first], dtype="S"))[0] < 0:
                msg = (f"{vd('scene')}: record {k} (scene {r['name']}): first_sample_token {first} "
                       f"not found in sample.json")
                self.problems.append(msg)
                self._scene_problems[k] = msg
        del samples

        # --- camera sample_data rows (streamed)
        cols = _Columns(("S", "S", "S", "S", "i8", "?", "i4", "i4", "S", "S", "S", "i2", "i8"))
        self._dropped = {}  # token -> why a camera-looking row was not indexed
        cs_channel, calib = self._cs_channel, self._calib
        sd_path = vd("sample_data")
        for k, r in enumerate(iter_json_array(sd_path)):
            cs = r.get("calibrated_sensor_token")
            if cs not in calib:
                if cs not in cs_channel:
                    fname = str(r.get("filename", ""))
                    if any(f"/{ch}/" in fname for ch in self.camera_channels) or "/CAM_" in fname:
                        why = (f"{sd_path}: record {r.get('token')}: calibrated_sensor_token "
                               f"{cs!r} not found in calibrated_sensor.json")
                        self._dropped[r.get("token")] = why
                        self.problems.append(why)
                continue
            try:
                cols.append((r["token"], r["sample_token"], r["ego_pose_token"], cs, int(r["timestamp"]),
                             bool(r["is_key_frame"]), int(r.get("height") or 0), int(r.get("width") or 0),
                             r["filename"], r.get("prev", ""), r.get("next", ""),
                             channel_index[calib[cs][0]], k))
            except (KeyError, TypeError, ValueError) as exc:
                # a problem of this record: listed, the record left out (its scene then fails where
                # its chain needs it), the rest of the table still checked
                why = f"{sd_path}: record {k} ({r.get('token')}): missing or bad field {exc}"
                self._dropped[r.get("token")] = why
                self.problems.append(why)
        (tok, smp, ego, cst, ts, key, h, w, fname, prev, nxt, chan, rec) = cols.finish()
        order = np.argsort(tok, kind="stable")
        tok, smp, ego, cst, ts, key, h, w, fname, prev, nxt, chan, rec = (
            a[order] for a in (tok, smp, ego, cst, ts, key, h, w, fname, prev, nxt, chan, rec))
        dup = np.flatnonzero(tok[1:] == tok[:-1])
        self._bad_sd = {}  # sample_data token (bytes) -> its problem
        for i in dup:
            msg = f"{vd('sample_data')}: record {rec[i + 1]}: duplicate token {_tok(tok[i])} (also record {rec[i]})"
            if bytes(tok[i]) not in self._bad_sd:
                self.problems.append(msg)
            self._bad_sd.setdefault(bytes(tok[i]), msg)
        self._sd_token, self._sd_time, self._sd_key = tok, ts, key
        self._sd_hw = np.stack([h, w], axis=1) if len(h) else np.zeros((0, 2), dtype=np.int32)
        self._sd_file, self._sd_channel, self._sd_cs = fname, chan, cst
        self._sd_prev, self._sd_next = _lookup(tok, prev), _lookup(tok, nxt)
        self._sd_prev_tok, self._sd_next_tok = prev, nxt
        self._sd_sample = _lookup(self._sample_tokens, smp)
        self._sd_sample_tok = smp
        self._sd_scene = np.where(self._sd_sample >= 0, self._sample_scene[np.maximum(self._sd_sample, 0)], _DANGLING)
        for i in np.flatnonzero(self._sd_sample < 0):
            self.problems.append(f"{vd('sample_data')}: record {_tok(tok[i])}: sample_token {_tok(smp[i])!r} "
                                 f"not found in sample.json")
        for arr, toks, field in ((self._sd_prev, prev, "prev"), (self._sd_next, nxt, "next")):
            for i in np.flatnonzero(arr == _DANGLING):
                why = self._dropped.get(_tok(toks[i]), "")
                self.problems.append(f"{vd('sample_data')}: record {_tok(tok[i])}: {field} token {_tok(toks[i])} "
                                     f"not found among camera sample_data records" + (f" ({why})" if why else ""))

        # --- ego poses of camera rows (streamed, filtered by the tokens camera rows reference)
        needed = set(np.unique(ego).tolist())
        ecols = _Columns(("S", "i8", "3f8", "4f8", "i8"))
        ego_path = vd("ego_pose")
        self._bad_tokens = {}  # token (bytes) -> the problem of the record(s) behind it
        for k, r in enumerate(iter_json_array(ego_path)):
            t = r.get("token")
            if not isinstance(t, str) or t.encode("ascii", "replace") not in needed:
                continue
            msg = _pose_problem(r, f"{ego_path}: record {k} (token {t})")
            if msg is not None:
                self.problems.append(msg)
                self._bad_tokens.setdefault(t.encode("ascii", "replace"), msg)
                ecols.append((t, 0, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], k))
                continue
            ecols.append((t, int(r.get("timestamp", 0)), r["translation"], r["rotation"], k))
        etok, ets, etr, erot, erec = ecols.finish()
        order = np.argsort(etok, kind="stable")
        etok, ets, etr, erot, erec = etok[order], ets[order], etr[order], erot[order], erec[order]
        for i in np.flatnonzero(etok[1:] == etok[:-1]):
            same = np.array_equal(etr[i], etr[i + 1]) and np.array_equal(erot[i], erot[i + 1])
            msg = (f"{ego_path}: record {erec[i + 1]}: duplicate token {_tok(etok[i])} (also record {erec[i]}"
                   + (")" if same else ", with another pose)"))
            self.problems.append(msg)
            self._bad_tokens.setdefault(bytes(etok[i]), msg)
        self._ego_token, self._ego_time, self._ego_t, self._ego_q = etok, ets, etr, erot
        self._sd_ego = _lookup(self._ego_token, ego)
        self._sd_ego_tok = ego
        for i in np.flatnonzero(self._sd_ego == _DANGLING):
            self.problems.append(f"{vd('sample_data')}: record {_tok(tok[i])}: ego_pose_token {_tok(ego[i])} "
                                 f"not found in ego_pose.json")

        # --- per-scene groups of camera rows: rows sorted by (scene, channel, time)
        group = np.lexsort((self._sd_time, self._sd_channel, self._sd_scene))
        self._group_rows = group
        scene_sorted = self._sd_scene[group]
        n_scenes = len(self._scenes)
        self._group_start = np.searchsorted(scene_sorted, np.arange(n_scenes + 1))

    # ------------------------------------------------------------------ scenes and splits
    def scene_record(self, name: str) -> dict:
        """The ``scene.json`` record of scene ``name``."""
        return self._scenes[self._scene_idx(name)]

    def _scene_idx(self, name: str) -> int:
        k = self._scene_index.get(name)
        if k is None:
            some = ", ".join(list(self._scene_index)[:5])
            raise DataError(f"{self._table('scene')}: no scene {name!r} (this version has "
                            f"{len(self._scene_index)} scenes: {some}{', ...' if len(self._scene_index) > 5 else ''})")
        return k

    def split_names(self) -> list:
        return sorted(set(self.custom_splits) | set(OFFICIAL_SPLITS))

    def split_of(self, name: str) -> str | None:
        for split, names in self.custom_splits.items():
            if name in names:
                return split
        return official_split_of(name, mini="mini" in self.version)

    def sequence_names(self, split: str | None = None) -> list:
        names = list(self._scene_index)
        if split is None:
            return names
        if split in self.custom_splits:
            wanted = set(self.custom_splits[split])
        elif split in OFFICIAL_SPLITS:
            wanted = set(OFFICIAL_SPLITS[split])
        else:
            raise ConfigError(f"unknown split {split!r} for {self.version_dir}; known: {', '.join(self.split_names())}")
        return [n for n in names if n in wanted]

    # ------------------------------------------------------------------ chains
    def _rows_of(self, scene_idx: int, channel_idx: int) -> np.ndarray:
        rows = self._group_rows[self._group_start[scene_idx]:self._group_start[scene_idx + 1]]
        return rows[self._sd_channel[rows] == channel_idx]

    def _first_keyframe(self, scene_idx: int, channel_idx: int, rows: np.ndarray) -> int | None:
        keyrows = rows[self._sd_key[rows]]
        if len(keyrows) == 0:
            return None
        rec = self._scenes[scene_idx]
        first = rec.get("first_sample_token")
        if first:
            pos = _lookup(self._sample_tokens, np.array([first], dtype="S"))[0]
        else:
            in_scene = np.flatnonzero(self._sample_scene == scene_idx)
            pos = in_scene[np.argmin(self._sample_time[in_scene])] if len(in_scene) else _DANGLING
        hit = keyrows[self._sd_sample[keyrows] == pos] if pos >= 0 else keyrows[:0]
        return int(hit[0]) if len(hit) else int(keyrows[np.argmin(self._sd_time[keyrows])])

    def _walk(self, scene_idx: int, channel: str, problems: list | None = None) -> np.ndarray:
        """Row indices of one camera's frames in one scene, in chain order.

        With ``problems`` given, problems are appended and the walk continues where it can;
        otherwise the first problem raises :class:`DataError`. A chain that leaves the scene is
        cut there (appended to ``problems`` when given, silently otherwise: that is the guard).
        """
        scene = self._scenes[scene_idx]
        label = f"scene {scene['name']} {channel}"

        def fail(msg):
            if problems is None:
                raise DataError(msg)
            problems.append(msg)

        ci = self.camera_channels.index(channel)
        rows = self._rows_of(scene_idx, ci)
        start = self._first_keyframe(scene_idx, ci, rows)
        if start is None:
            if len(rows):
                fail(f"{self._table('sample_data')}: {label}: {len(rows)} frames but no keyframe to start the chain")
            return np.zeros(0, dtype=np.int64)
        limit = len(rows) + 1
        back = []
        k = start
        while True:  # real data: the first keyframe has prev == ""; step back only within the scene
            p = int(self._sd_prev[k])
            if p == _DANGLING:
                fail(f"{self._table('sample_data')}: {label}: record {_tok(self._sd_token[k])}: prev token "
                     f"{_tok(self._sd_prev_tok[k])} not found")
                break
            if p < 0 or self._sd_scene[p] != scene_idx or len(back) > limit:
                break
            back.append(p)
            k = p
        chain = back[::-1] + [start]
        seen = set(chain)
        k = start
        while True:
            n = int(self._sd_next[k])
            if n == _MISSING:
                break
            if n == _DANGLING:
                fail(f"{self._table('sample_data')}: {label}: record {_tok(self._sd_token[k])}: next token "
                     f"{_tok(self._sd_next_tok[k])} not found")
                break
            if self._sd_scene[n] != scene_idx:
                if problems is not None:
                    other = self._sd_scene[n]
                    where = self._scenes[other]["name"] if other >= 0 else "an unknown scene"
                    problems.append(f"{self._table('sample_data')}: {label}: chain leaves the scene at record "
                                    f"{_tok(self._sd_token[k])} (next {_tok(self._sd_token[n])} is in {where})")
                break
            if n in seen:
                fail(f"{self._table('sample_data')}: {label}: chain loops back to record {_tok(self._sd_token[n])}")
                break
            seen.add(n)
            chain.append(n)
            k = n
        return np.asarray(chain, dtype=np.int64)

    def _stream(self, scene_idx: int, channel: str, rows: np.ndarray, problems: list | None = None):
        """Build the :class:`CameraStream` of ``rows`` (chain order)."""
        label = f"scene {self._scenes[scene_idx]['name']} {channel}"

        def fail(msg):
            if problems is None:
                raise DataError(msg)
            problems.append(msg)
            return None

        # problems of the records this stream is built from (listed in self.problems at load,
        # so a check, which passes ``problems``, has them already): the stream cannot be trusted
        known = self.record_problems(rows)
        if known:
            if problems is not None:
                return None
            raise DataError(f"{label}: {known[0]}" + (f" (and {len(known) - 1} more problem(s) in its records)"
                                                      if len(known) > 1 else ""))
        bad = rows[self._sd_ego[rows] < 0]
        if len(bad):
            return fail(f"{self._table('ego_pose')}: {label}: ego_pose_token {_tok(self._sd_ego_tok[bad[0]])} "
                        f"(of sample_data {_tok(self._sd_token[bad[0]])}) not found"
                        + (f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""))
        cs_tokens = np.unique(self._sd_cs[rows])
        if len(cs_tokens) != 1:
            return fail(f"{self._table('calibrated_sensor')}: {label}: calibration changes within the scene "
                        f"({len(cs_tokens)} calibrated_sensor tokens)")
        cs_token = _tok(cs_tokens[0])
        cs = self._calib[cs_token][1]
        where = f"{self._table('calibrated_sensor')}: record {cs_token}"
        k = np.asarray(cs.get("camera_intrinsic") or [], dtype=np.float64)
        if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
            return fail(f"{where}: camera_intrinsic must be a 3x3 matrix with fx, fy > 0 ({channel})")
        try:
            t_vc = geometry.poses_from_translation_quat_wxyz(_vec3(cs, "translation", where),
                                                             _quat(cs, "rotation", where))
        except GeometryError as exc:
            return fail(f"{where}: {exc}")
        e = self._sd_ego[rows]
        try:
            poses = geometry.poses_from_translation_quat_wxyz(self._ego_t[e], self._ego_q[e])
        except GeometryError as exc:  # records are validated at load; kept as a guard naming the right table
            return fail(f"{self._table('ego_pose')}: {label}: {exc}")
        stamps_us = self._sd_time[rows]
        steps = np.diff(stamps_us)
        if np.any(steps <= 0):
            i = int(np.flatnonzero(steps <= 0)[0])
            return fail(f"{self._table('sample_data')}: {label}: timestamps not increasing along the chain at "
                        f"record {_tok(self._sd_token[rows[i + 1]])} ({stamps_us[i]} then {stamps_us[i + 1]} us)")
        times = stamps_us.astype(np.float64) * 1e-6
        paths = tuple(self.root / _tok(f) if not isinstance(f, str) else self.root / f for f in self._sd_file[rows])
        hw = self._sd_hw[rows[0]]
        size = (int(hw[0]), int(hw[1])) if hw[0] > 0 and hw[1] > 0 else read_image_size(paths[0])
        return CameraStream(
            channel=channel, timestamps=times, image_paths=paths, intrinsics=k, image_size=size,
            T_vehicle_camera=t_vc, ego_poses=Trajectory(poses, times, frame="world<-vehicle", name=label),
            is_key_frame=self._sd_key[rows].copy(),
        )

    def record_problems(self, rows) -> list:
        """The load-time problems (duplicate tokens, non-finite values, bad quaternions) of the
        sample_data rows ``rows`` and of the ego_pose / calibrated_sensor records they reference."""
        out = []
        for r in rows:
            for table, token in ((self._bad_sd, bytes(self._sd_token[r])),
                                 (self._bad_tokens, bytes(self._sd_ego_tok[r])),
                                 (self._bad_cs, _tok(self._sd_cs[r]))):
                msg = table.get(token)
                if msg is not None and msg not in out:
                    out.append(msg)
        return out

    def _check_channels(self, cameras) -> tuple:
        if cameras is None:
            return self.camera_channels
        out = []
        for ch in cameras:
            if ch not in self.camera_channels:
                mod = self._sensor_channels.get(ch)
                what = f"a {mod} sensor, not a camera" if mod else "not a sensor of this dataset"
                raise DataError(f"{self._table('sensor')}: channel {ch!r} is {what}; cameras: "
                                f"{', '.join(self.camera_channels)}")
            out.append(ch)
        return tuple(out)

    # ------------------------------------------------------------------ public
    def sequence(self, name: str, cameras=None) -> Sequence:
        """Scene ``name`` (e.g. ``"scene-0061"``) with one :class:`CameraStream` per camera.

        Args:
            cameras: channels to read (default: every camera the scene has, in
                :data:`CAMERA_CHANNELS` order).

        Raises:
            DataError: unknown scene, a non-camera channel, an empty scene (no camera frames),
                or a broken reference met on the scene's chains (names the file and token).
        """
        idx = self._scene_idx(name)
        rec = self._scenes[idx]
        if idx in self._scene_problems:
            raise DataError(self._scene_problems[idx])
        streams = {}
        for ch in self._check_channels(cameras):
            rows = self._walk(idx, ch)
            if len(rows):
                streams[ch] = self._stream(idx, ch, rows)
        if not streams:
            raise DataError(f"{self._table('scene')}: scene {name} (token {rec['token']}) is empty: "
                            f"no camera frames" + ("" if cameras is None else f" for {', '.join(cameras)}"))
        default = "CAM_FRONT" if "CAM_FRONT" in streams else next(iter(streams))
        description = str(rec.get("description", ""))
        condition, flags = condition_from_description(description)
        route = self._synthetic_routes().get(name)
        if route is not None:
            flags = {**flags, "route": route}  # the pairing key of a route rendered under several conditions
        return Sequence(name=name, dataset="nuscenes", cameras=streams, default_camera=default,
                        description=description, condition=condition, flags=flags, split=self.split_of(name))

    def condition_of(self, name: str) -> str:
        return condition_from_description(str(self.scene_record(name).get("description", "")))[0]

    def camera_names(self) -> tuple:
        return tuple(self.camera_channels)

    def _synthetic_routes(self) -> dict:
        """Scene name -> route name from the synthetic world's manifest (``scene_routes``), or {}."""
        if not hasattr(self, "_routes_cache"):
            routes = {}
            manifest = self.root / "vobench_synth.json"
            if manifest.is_file():
                try:
                    data = json.loads(manifest.read_text())
                except (OSError, ValueError) as exc:
                    raise DataError(f"{manifest}: not readable JSON ({exc})") from None
                found = data.get("scene_routes", {}) if isinstance(data, dict) else {}
                if not isinstance(found, dict):
                    raise DataError(f"{manifest}: 'scene_routes' must map scene names to route names")
                routes = {str(k): str(v) for k, v in found.items()}
            self._routes_cache = routes
        return self._routes_cache

    def identity_files(self) -> list:
        manifest = self.root / "vobench_synth.json"  # the synthetic world's render manifest
        return sorted(self.version_dir.glob("*.json")) + ([manifest] if manifest.is_file() else [])

    def scene_rows(self, name: str) -> dict:
        """Camera -> number of camera sample_data records whose sample belongs to scene ``name``
        (independent of the chains; ``vobench data check`` compares the two)."""
        idx = self._scene_idx(name)
        return {ch: int(len(self._rows_of(idx, k))) for k, ch in enumerate(self.camera_channels)}

    def __repr__(self) -> str:
        return (f"NuScenes({str(self.root)!r}, version={self.version!r}, {len(self._scenes)} scenes, "
                f"{len(self._sd_token)} camera frames)")
