"""Demonstrations in the formats users record them in: LeRobot datasets and diffusion_policy
Zarr replay buffers, read into (and written from) the same `Demos` the safetensors file gives.

- **LeRobot** (v2.x: `data/chunk-*/episode_*.parquet`; v3.0: `data/chunk-*/file-*.parquet`
  with many episodes per file): `meta/info.json` names the features and the `fps`; every
  Parquet file under `data/` is read with pyarrow, rows sorted by `(episode_index,
  frame_index)`. Each episode's frames must be `0 … T-1` without gaps. Nothing is downloaded.
- **Zarr** (diffusion_policy's `ReplayBuffer`: `data/<key>`, `meta/episode_ends`; a directory
  store or a `.zip`): read with zarr-python (format 2 or 3).

Observation keys: one name, or several separated by commas, each flattened to `[N, -1]` and
concatenated in the order given (diffusion_policy's Push-T low-dim obs is `keypoint,state`).
The libraries are imported on first use, so the safetensors path needs neither.

Camera frames (`image_key`, a camera policy's input, docs/encoder.md): a LeRobot feature of
`dtype: image` (a Parquet struct column of PNG/JPEG `bytes`, or a `path` under the dataset,
decoded with Pillow) or `dtype: video` (v2.x: one MP4 per episode and camera at
`info.json`'s `video_path`, decoded with PyAV, frame `i` of the file for `frame_index` i);
a Zarr array `data/<key>` `[N, H, W, C]` (diffusion_policy's image replay buffers keep `img`
as float32 in 0–255). Frames become u8 `[N, H, W, C]`, resized (bilinear) to `image_size`
`(H, W)` when given: what the board's camera window would deliver.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from .demos import Demos

#: The observation and action keys each format uses when the caller names none.
DEFAULT_KEYS = {"lerobot": ("observation.state", "action"), "zarr": ("obs", "action")}


def detect(path: str | Path) -> str:
    """Which format `path` holds: "lerobot", "zarr" or "safetensors"."""
    p = Path(path)
    if p.is_dir():
        if (p / "meta" / "info.json").is_file():
            return "lerobot"
        if (p / ".zgroup").is_file() or (p / "zarr.json").is_file():
            return "zarr"
        raise ValueError(f"{p} is a directory but neither a LeRobot dataset (no meta/info.json) "
                         "nor a Zarr replay buffer (no .zgroup or zarr.json)")
    if p.suffix == ".zip":
        return "zarr"
    return "safetensors"


def _keys(obs_key: str | None, default: str) -> list[str]:
    keys = [k.strip() for k in (obs_key or default).split(",")]
    if not all(keys):
        raise ValueError(f"observation keys {obs_key!r} hold an empty name")
    return keys


def _episode_ends(episode: np.ndarray, frame: np.ndarray, source: Path) -> tuple[np.ndarray, torch.Tensor]:
    """The row order that sorts by (episode, frame), and the episodes' exclusive ends; refuses
    frame gaps or repeats, which would silently splice unrelated steps into one window."""
    order = np.lexsort((frame, episode))
    episode, frame = episode[order], frame[order]
    _, counts = np.unique(episode, return_counts=True)
    ends = np.cumsum(counts)
    starts = ends - counts
    expected = np.arange(len(frame)) - np.repeat(starts, counts)
    if not np.array_equal(frame, expected):
        bad = int(episode[np.argmax(frame != expected)])
        raise ValueError(f"{source}: episode {bad}'s frame_index is not 0, 1, 2, ... without gaps")
    return order, torch.from_numpy(ends.astype(np.int64))


def _to_f32(x: np.ndarray, name: str, source: Path) -> torch.Tensor:
    if not np.issubdtype(x.dtype, np.number):
        raise ValueError(f"{source}: '{name}' is {x.dtype}, not numeric")
    return torch.from_numpy(np.ascontiguousarray(x.reshape(x.shape[0], -1), dtype=np.float32))


def _u8_frames(frames: np.ndarray, image_size: tuple[int, int] | None, name: str, source: Path) -> torch.Tensor:
    """`[N, H, W, C]` (or `[N, H, W]`) frames as u8 `[N, H', W', C]`, resized to `image_size`."""
    if frames.ndim == 3:
        frames = frames[..., None]
    if frames.ndim != 4 or frames.shape[-1] not in (1, 3):
        raise ValueError(f"{source}: '{name}' frames must be [N, H, W, C] with 1 or 3 channels, got {list(frames.shape)}")
    if frames.dtype != np.uint8:
        if not np.issubdtype(frames.dtype, np.number):
            raise ValueError(f"{source}: '{name}' is {frames.dtype}, not pixels")
        frames = np.clip(np.rint(frames), 0, 255).astype(np.uint8)
    if image_size is not None and tuple(frames.shape[1:3]) != tuple(image_size):
        from PIL import Image

        h, w = image_size
        mode = "L" if frames.shape[-1] == 1 else "RGB"
        frames = np.stack([np.asarray(Image.fromarray(f.squeeze(-1) if mode == "L" else f, mode).resize(
            (w, h), Image.BILINEAR)).reshape(h, w, -1) for f in frames])
    return torch.from_numpy(np.ascontiguousarray(frames))


def _decode_image(cell: dict | None, root: Path, name: str, row: int) -> np.ndarray:
    """One LeRobot `dtype: image` cell (`{"bytes", "path"}`) as an array."""
    import io

    from PIL import Image

    if not cell or (not cell.get("bytes") and not cell.get("path")):
        raise ValueError(f"LeRobot dataset {root}: '{name}' row {row} holds no image")
    source = io.BytesIO(cell["bytes"]) if cell.get("bytes") else root / str(cell["path"])
    with Image.open(source) as image:
        return np.asarray(image.convert("L" if image.mode in ("L", "I;16", "1") else "RGB"))


def _decode_video(path: Path, frames: int, name: str) -> np.ndarray:
    """The first `frames` frames of an MP4 (PyAV), as `[frames, H, W, 3]` u8."""
    import av

    if not path.is_file():
        raise ValueError(f"LeRobot video '{name}' has no file {path}")
    out = []
    with av.open(str(path)) as container:
        for frame in container.decode(video=0):
            out.append(frame.to_ndarray(format="rgb24"))
            if len(out) == frames:
                break
    if len(out) < frames:
        raise ValueError(f"LeRobot video {path} has {len(out)} frames, its episode {frames}")
    return np.stack(out)


def load_lerobot(root: str | Path, obs_key: str | None = None, action_key: str | None = None,
                 image_key: str | None = None, image_size: tuple[int, int] | None = None) -> Demos:
    """A local LeRobot dataset directory as `Demos` (with the frames of `image_key`, module docs)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    if not isinstance(info, dict):
        raise ValueError(f"LeRobot dataset {root}: meta/info.json is a JSON {type(info).__name__}, not an object")
    features = info.get("features", {})
    if not isinstance(features, dict):
        raise ValueError(f"LeRobot dataset {root}: meta/info.json 'features' is {json.dumps(features)}, not an object")
    sfp_metadata = info.get("sfp_metadata", {})
    if not isinstance(sfp_metadata, dict):
        raise ValueError(
            f"LeRobot dataset {root}: meta/info.json 'sfp_metadata' is {json.dumps(sfp_metadata)}, not an object")
    obs_keys = _keys(obs_key, DEFAULT_KEYS["lerobot"][0])
    action_key = action_key or DEFAULT_KEYS["lerobot"][1]
    for key in [*obs_keys, action_key, "episode_index", "frame_index", *([image_key] if image_key else [])]:
        if key not in features:
            raise ValueError(f"LeRobot dataset {root} has no feature {key!r}; it has {sorted(features)}")
    image_dtype = features[image_key].get("dtype") if image_key else None
    if image_key and image_dtype not in ("image", "video"):
        raise ValueError(f"LeRobot dataset {root}: feature {image_key!r} is {image_dtype!r}, not image or video")
    files = sorted((root / "data").rglob("*.parquet"))
    if not files:
        raise ValueError(f"LeRobot dataset {root} has no Parquet files under data/")
    columns = [*dict.fromkeys([*obs_keys, action_key, "episode_index", "frame_index",
                               *([image_key] if image_dtype == "image" else [])])]
    table = pa.concat_tables([pq.read_table(f, columns=columns) for f in files])

    def column(name: str) -> np.ndarray:
        col = table.column(name).combine_chunks()
        if pa.types.is_list(col.type) or pa.types.is_large_list(col.type) or pa.types.is_fixed_size_list(col.type):
            widths = np.unique(pa.compute.list_value_length(col).to_numpy(zero_copy_only=False))
            if len(widths) != 1:
                raise ValueError(f"LeRobot dataset {root}: '{name}' rows have different lengths {widths.tolist()}")
            return col.flatten().to_numpy(zero_copy_only=False).reshape(len(col), int(widths[0]))
        return col.to_numpy(zero_copy_only=False)

    order, ends = _episode_ends(column("episode_index"), column("frame_index"), root)
    obs = torch.cat([_to_f32(column(k)[order], k, root) for k in obs_keys], dim=1)
    action = _to_f32(column(action_key)[order], action_key, root)
    metadata = {str(k): str(v) for k, v in sfp_metadata.items()}
    metadata.setdefault("task", _lerobot_task(root) or root.name)
    metadata.setdefault("control_hz", str(info.get("fps", "unstated")))
    metadata.update({"format": f"lerobot {info.get('codebase_version', '?')}", "obs_keys": ",".join(obs_keys),
                     "action_key": action_key})
    frames = None
    if image_dtype == "image":
        cells = table.column(image_key).to_pylist()
        frames = np.stack([_decode_image(cells[i], root, image_key, int(i)) for i in order])
    elif image_dtype == "video":
        template = info.get("video_path")
        if not isinstance(template, str):
            raise ValueError(f"LeRobot dataset {root}: a video feature needs info.json's 'video_path'")
        chunk = int(info.get("chunks_size", 1000))
        lengths = torch.diff(ends, prepend=torch.zeros(1, dtype=torch.int64)).tolist()
        episode_ids = np.unique(column("episode_index"))
        frames = np.concatenate([_decode_video(
            root / template.format(episode_chunk=int(e) // chunk, video_key=image_key, episode_index=int(e)),
            n, image_key) for e, n in zip(episode_ids, lengths)])
    if frames is not None:
        metadata["image_key"] = image_key
        return Demos(obs, action, ends, metadata, _u8_frames(frames, image_size, image_key, root))
    return Demos(obs, action, ends, metadata)


def _lerobot_task(root: Path) -> str | None:
    """The dataset's task descriptions (v2: tasks.jsonl, v3: tasks.parquet), joined by ' | '."""
    jsonl = root / "meta" / "tasks.jsonl"
    if jsonl.is_file():
        tasks = []
        for number, line in enumerate(jsonl.read_text().splitlines(), 1):
            if not line.strip():
                continue
            entry = json.loads(line)
            if not isinstance(entry, dict) or "task" not in entry:
                raise ValueError(f"LeRobot dataset {root}: meta/tasks.jsonl line {number} has no 'task' field")
            tasks.append(str(entry["task"]))
        return " | ".join(tasks) or None
    parquet = root / "meta" / "tasks.parquet"
    if parquet.is_file():
        import pyarrow.parquet as pq

        table = pq.read_table(parquet)
        names = table.column("task").to_pylist() if "task" in table.column_names else []
        return " | ".join(map(str, names)) or None
    return None


def load_zarr(path: str | Path, obs_key: str | None = None, action_key: str | None = None,
              image_key: str | None = None, image_size: tuple[int, int] | None = None) -> Demos:
    """A diffusion_policy Zarr replay buffer (directory or .zip) as `Demos` (with the frames of
    `image_key`, module docs)."""
    import zarr

    path = Path(path)
    store = zarr.storage.ZipStore(str(path), mode="r") if path.suffix == ".zip" else str(path)
    root = zarr.open_group(store, mode="r")
    for group in ("data", "meta"):
        if group not in root:
            raise ValueError(f"Zarr replay buffer {path} has no '{group}' group")
    data = root["data"]
    obs_keys = _keys(obs_key, DEFAULT_KEYS["zarr"][0])
    action_key = action_key or DEFAULT_KEYS["zarr"][1]
    for key in [*obs_keys, action_key, *([image_key] if image_key else [])]:
        if key not in data:
            raise ValueError(f"Zarr replay buffer {path} has no 'data/{key}'; it has {sorted(data.array_keys())}")
    if "episode_ends" not in root["meta"]:
        raise ValueError(f"Zarr replay buffer {path} has no 'meta/episode_ends'")
    obs = torch.cat([_to_f32(np.asarray(data[k][...]), k, path) for k in obs_keys], dim=1)
    action = _to_f32(np.asarray(data[action_key][...]), action_key, path)
    ends = torch.from_numpy(np.asarray(root["meta"]["episode_ends"][...]).astype(np.int64))
    metadata = {str(k): str(v) for k, v in root.attrs.asdict().items()}
    metadata.setdefault("task", path.name)
    metadata.setdefault("control_hz", "unstated")
    metadata.update({"format": "zarr", "obs_keys": ",".join(obs_keys), "action_key": action_key})
    if image_key:
        metadata["image_key"] = image_key
        frames = _u8_frames(np.asarray(data[image_key][...]), image_size, image_key, path)
        return Demos(obs, action, ends, metadata, frames)
    return Demos(obs, action, ends, metadata)


def save_lerobot(demos: Demos, root: str | Path, fps: int = 10, episodes_per_file: int = 1) -> Path:
    """Write `demos` as a LeRobot dataset with pyarrow: v2.1 (one file per episode) or, with
    `episodes_per_file > 1`, v3.0-style files holding several episodes each."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    starts = demos.episode_starts()
    obs, action = demos.obs.numpy(), demos.action.numpy()
    ends = demos.episode_ends.tolist()
    for first in range(0, demos.n_episodes, episodes_per_file):
        episodes = range(first, min(first + episodes_per_file, demos.n_episodes))
        rows = np.concatenate([np.arange(int(starts[e]), ends[e]) for e in episodes])
        episode = np.concatenate([np.full(ends[e] - int(starts[e]), e) for e in episodes])
        frame = rows - starts.numpy()[episode]
        table = pa.table({
            "observation.state": pa.FixedSizeListArray.from_arrays(obs[rows].reshape(-1), demos.obs_dim),
            "action": pa.FixedSizeListArray.from_arrays(action[rows].reshape(-1), demos.action_dim),
            "timestamp": pa.array((frame / fps).astype(np.float32)),
            "frame_index": pa.array(frame.astype(np.int64)),
            "episode_index": pa.array(episode.astype(np.int64)),
            "index": pa.array(rows.astype(np.int64)),
            "task_index": pa.array(np.zeros(len(rows), dtype=np.int64)),
        })
        name = f"episode_{first:06d}" if episodes_per_file == 1 else f"file-{first // episodes_per_file:03d}"
        out = root / "data" / "chunk-000" / f"{name}.parquet"
        out.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, out)
    feature = lambda dtype, n: {"dtype": dtype, "shape": [n], "names": None}  # noqa: E731
    info = {
        "codebase_version": "v2.1" if episodes_per_file == 1 else "v3.0", "fps": fps,
        "total_episodes": demos.n_episodes, "total_frames": int(ends[-1]),
        "features": {"observation.state": feature("float32", demos.obs_dim),
                     "action": feature("float32", demos.action_dim), "timestamp": feature("float32", 1),
                     **{k: feature("int64", 1) for k in ("frame_index", "episode_index", "index", "task_index")}},
        "sfp_metadata": demos.metadata,
    }
    (root / "meta").mkdir(parents=True, exist_ok=True)
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    (root / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": demos.metadata.get("task", "")}) + "\n")
    return root


def save_zarr(demos: Demos, path: str | Path, obs_key: str = "obs", zarr_format: int = 2) -> Path:
    """Write `demos` as a diffusion_policy replay buffer with zarr-python (directory store)."""
    import zarr

    root = zarr.open_group(str(path), mode="w", zarr_format=zarr_format)
    root.attrs.update(demos.metadata)
    data, meta = root.create_group("data"), root.create_group("meta")
    for name, x in ((obs_key, demos.obs.numpy()), ("action", demos.action.numpy())):
        data.create_array(name, data=x, chunks=(max(1, min(len(x), 1000)), x.shape[1]))
    meta.create_array("episode_ends", data=demos.episode_ends.numpy())
    return Path(path)
