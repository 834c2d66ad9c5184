"""A user's 14-d observation / 7-d action LeRobot v2.1 dataset, written with pyarrow alone."""
import json, sys
from pathlib import Path
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

root = Path(sys.argv[1])
(root / "meta").mkdir(parents=True, exist_ok=True)
(root / "data" / "chunk-000").mkdir(parents=True, exist_ok=True)
rng = np.random.default_rng(0)
gain = rng.normal(size=(7, 14)).astype(np.float32) / 4
episodes, length = 40, 30
total = 0
for e in range(episodes):
    obs = np.zeros((length, 14), np.float32)
    act = np.zeros((length, 7), np.float32)
    x = rng.normal(size=14).astype(np.float32)
    for t in range(length):
        obs[t] = x
        act[t] = np.tanh(gain @ x)
        x = 0.9 * x + 0.1 * np.concatenate([act[t], act[t]]) + 0.05 * rng.normal(size=14).astype(np.float32)
    table = pa.table({
        "observation.state": pa.array(list(obs), type=pa.list_(pa.float32(), 14)),
        "action": pa.array(list(act), type=pa.list_(pa.float32(), 7)),
        "episode_index": pa.array([e] * length, type=pa.int64()),
        "frame_index": pa.array(list(range(length)), type=pa.int64()),
        "timestamp": pa.array([t / 20 for t in range(length)], type=pa.float32()),
        "index": pa.array(list(range(total, total + length)), type=pa.int64()),
        "task_index": pa.array([0] * length, type=pa.int64()),
    })
    pq.write_table(table, root / "data" / "chunk-000" / f"episode_{e:06d}.parquet")
    total += length
info = {"codebase_version": "v2.1", "robot_type": "panda", "fps": 20, "total_episodes": episodes,
        "total_frames": total, "features": {
            "observation.state": {"dtype": "float32", "shape": [14]},
            "action": {"dtype": "float32", "shape": [7]},
            "episode_index": {"dtype": "int64", "shape": [1]},
            "frame_index": {"dtype": "int64", "shape": [1]},
            "timestamp": {"dtype": "float32", "shape": [1]},
            "index": {"dtype": "int64", "shape": [1]},
            "task_index": {"dtype": "int64", "shape": [1]}}}
(root / "meta" / "info.json").write_text(json.dumps(info, indent=2))
(root / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": "reach with a 7-DoF arm"}) + "\n")
print(root)
