"""What viewpoint augmentation trains on: one demo frame from its nominal cameras and from each moved copy.

    .venv/bin/python scripts/view_copies.py <demo store with view copies> <out.png> [--frame N]

One row per camera: the frame as recorded, then its K copies (demos.view_augment), each titled with how far its
camera moved and turned from the nominal pose (from the extrinsics the store keeps with every copy).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from vggtdp.data.demo_store import VIEW_COPIES, open_demo_store  # noqa: E402


def pose_change(nominal: np.ndarray, moved: np.ndarray) -> tuple[float, float]:
    """(centimetres moved, degrees turned) between two camera-to-world poses."""
    turn = nominal[:3, :3].T @ moved[:3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(turn) - 1) / 2, -1, 1)))
    return float(np.linalg.norm(moved[:3, 3] - nominal[:3, 3]) * 100), float(angle)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("store", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--frame", type=int, default=0, help="the frame shown (default the first)")
    args = parser.parse_args()
    store = open_demo_store(args.store)
    if not store.view_copies:
        sys.exit(f"{args.store} holds no view copies: make it with demos.view_augment.copies above 0")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cameras, k, i = store.cameras, store.view_copies, args.frame
    fig, axes = plt.subplots(len(cameras), 1 + k, figsize=(2.2 * (1 + k), 2.4 * len(cameras)), squeeze=False)
    for row, cam in enumerate(cameras):
        nominal = store[f"data/extrinsics/{cam}"][i]
        axes[row, 0].imshow(store[f"data/rgb/{cam}"][i])
        axes[row, 0].set_title(f"{cam}: nominal", fontsize=8)
        for copy in range(k):
            moved, turned = pose_change(nominal, store[f"{VIEW_COPIES}/extrinsics/{cam}"][i, copy])
            axes[row, 1 + copy].imshow(store[f"{VIEW_COPIES}/rgb/{cam}"][i, copy])
            axes[row, 1 + copy].set_title(f"copy {copy + 1}: {moved:.1f} cm, {turned:.1f} deg", fontsize=8)
    for ax in axes.flat:
        ax.axis("off")
    fig.suptitle(f"{store.attrs['task']}, frame {i}: the views training draws from", fontsize=9)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
