"""Check a synthetic nuScenes set (``occdata synth nuscenes OUT``) with the official devkit (not a test).

Run with the devkit's own venv (nuscenes-devkit is never a dependency of occdata; this script imports no
occdata module, only numpy and the devkit, and reads the truth files directly)::

    occdata synth nuscenes /tmp/nusc --scenes 2 --samples 4
    /work/venv-nusc/bin/python benchmarks/nuscenes_devkit_check.py /tmp/nusc

What it checks, for every key frame of every scene:

1. ``NuScenes(version="v1.0-mini", dataroot=OUT)`` loads the set.
2. For each of the 6 cameras, ``nusc.explorer.map_pointcloud_to_image(lidar_token, camera_token)``: its
   points (u, v and the depth it colours them by) against the truth (each written point's global position,
   taken to the camera at the camera's own ego pose, in float64, and kept by the devkit's rule: depth > 1 m,
   1 px inside the image). The devkit transforms the float32 point cloud in place, so its values are rounded
   to float32 after every step, the largest rounding where they are global coordinates (hundreds of metres):
   half a float32 ulp of the largest global coordinate. The difference is reported in 3D (the devkit's (u, v,
   depth) lifted back to the camera frame) against that ulp.
3. ``nusc.get_sample_data(camera_token, box_vis_level=BoxVisibility.ANY)``: the boxes it returns are exactly
   the annotated truth boxes whose corners pass the devkit's ANY rule (computed here from the truth), and
   their corners equal the truth's corners in the camera frame.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.geometry_utils import BoxVisibility

CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT")
# the devkit's Box.corners() order as indices of the truth's (occdata.geometry.box_corners: top face first,
# counter-clockwise from front-left; the devkit: front face first)
DEVKIT_FROM_TRUTH = [0, 1, 5, 4, 3, 2, 6, 7]


def quaternion_matrix(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def global_to_camera(nusc: NuScenes, cam_token: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R, t) with p_cam = R p_global + t at the camera's own ego pose, and the intrinsic K."""
    sd = nusc.get("sample_data", cam_token)
    cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    pose = nusc.get("ego_pose", sd["ego_pose_token"])
    Re, te = quaternion_matrix(pose["rotation"]), np.array(pose["translation"])
    Rc, tc = quaternion_matrix(cs["rotation"]), np.array(cs["translation"])
    R = Rc.T @ Re.T
    return R, -Rc.T @ (Re.T @ te + tc), np.array(cs["camera_intrinsic"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", help="the dataroot written by occdata synth nuscenes")
    args = parser.parse_args()
    root = Path(args.out)
    nusc = NuScenes(version="v1.0-mini", dataroot=str(root), verbose=True)
    worst = {"points_3d": 0.0, "u": 0.0, "v": 0.0, "depth": 0.0, "corners": 0.0, "ulp": 0.0}
    n_points = n_images = n_boxes = 0
    failures: list[str] = []
    for scene in nusc.scene:
        truth_dir = root / "truth" / scene["name"]
        with np.load(truth_dir / "boxes.npz") as z:
            corners_global, instance_tokens = z["corners_global"], list(z["instance_token"])
        token = scene["first_sample_token"]
        while token:
            sample = nusc.get("sample", token)
            lidar_token = sample["data"]["LIDAR_TOP"]
            with np.load(truth_dir / "LIDAR_TOP" / f"{lidar_token}.npz") as z:
                points_global = z["points_global"]
            ulp = float(np.spacing(np.float32(np.abs(points_global).max())))
            worst["ulp"] = max(worst["ulp"], ulp)
            for ch in CAMERAS:
                cam_token = sample["data"][ch]
                sd = nusc.get("sample_data", cam_token)
                R, t, K = global_to_camera(nusc, cam_token)
                cam = points_global @ R.T + t
                uv = cam @ K.T
                uv = uv[:, :2] / uv[:, 2:]
                keep = (cam[:, 2] > 1) & (uv[:, 0] > 1) & (uv[:, 0] < sd["width"] - 1)
                keep &= (uv[:, 1] > 1) & (uv[:, 1] < sd["height"] - 1)
                points, depth, _ = nusc.explorer.map_pointcloud_to_image(lidar_token, cam_token)
                if points.shape[1] != keep.sum():
                    failures.append(f"{scene['name']} {ch}: devkit kept {points.shape[1]} points, truth {keep.sum()}")
                    continue
                f, cx, cy = K[0, 0], K[0, 2], K[1, 2]
                lifted = np.stack([(points[0] - cx) * depth / f, (points[1] - cy) * depth / f, depth], axis=1)
                worst["points_3d"] = max(worst["points_3d"], float(np.abs(lifted - cam[keep]).max(initial=0)))
                worst["u"] = max(worst["u"], float(np.abs(points[0] - uv[keep, 0]).max(initial=0)))
                worst["v"] = max(worst["v"], float(np.abs(points[1] - uv[keep, 1]).max(initial=0)))
                worst["depth"] = max(worst["depth"], float(np.abs(depth - cam[keep, 2]).max(initial=0)))
                n_points += int(keep.sum())
                n_images += 1
                # boxes: the devkit's, against the truth's through the same camera
                _, boxes, _ = nusc.get_sample_data(cam_token, box_vis_level=BoxVisibility.ANY)
                expected = set()
                for ann_token in sample["anns"]:
                    ann = nusc.get("sample_annotation", ann_token)
                    c = corners_global[instance_tokens.index(ann["instance_token"])] @ R.T + t
                    img = c @ K.T
                    img = img[:, :2] / img[:, 2:]
                    visible = (img[:, 0] > 0) & (img[:, 0] < sd["width"]) & (img[:, 1] > 0) & (img[:, 1] < sd["height"])
                    visible &= c[:, 2] > 1
                    if visible.any() and (c[:, 2] > 0.1).all():
                        expected.add(ann_token)
                got = {b.token for b in boxes}
                if got != expected:
                    failures.append(f"{scene['name']} {ch}: devkit boxes {len(got)}, truth {len(expected)}")
                for b in boxes:
                    ann = nusc.get("sample_annotation", b.token)
                    c = corners_global[instance_tokens.index(ann["instance_token"])] @ R.T + t
                    diff = np.abs(b.corners().T - c[DEVKIT_FROM_TRUTH]).max()
                    worst["corners"] = max(worst["corners"], float(diff))
                    n_boxes += 1
            token = sample["next"]
    print(
        json.dumps(
            {
                "scenes": len(nusc.scene),
                "samples": len(nusc.sample),
                "camera_images_checked": n_images,
                "points_compared": n_points,
                "boxes_compared": n_boxes,
                "float32_ulp_at_largest_global_coordinate_m": worst["ulp"],
                "max_point_error_3d_m": worst["points_3d"],
                "max_point_error_3d_in_ulps": worst["points_3d"] / worst["ulp"] if worst["ulp"] else None,
                "max_u_error_px": worst["u"],
                "max_v_error_px": worst["v"],
                "max_depth_error_m": worst["depth"],
                "max_box_corner_error_m": worst["corners"],
                "failures": failures,
            },
            indent=1,
        )
    )
    ok = not failures and worst["points_3d"] <= 4 * worst["ulp"] and worst["corners"] <= 1e-9
    print("OK" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
