"""The report's encoder-geometry table."""

from vggtdp.report.results import geometry_table


def _metrics(rotation, **extra):
    return {"depth_abs_rel": 0.05, "depth_delta1": 0.97, "rotation_error_deg_median": rotation,
            "translation_error_m_median": 0.12, **extra}


def test_geometry_table_gives_the_camera_heads_rotation_beside_the_rays_fit():
    lines = geometry_table({"pretrained": _metrics(3.9, camera_head_rotation_error_deg_median=4.5),
                            "mean_baseline": _metrics(19.57)})
    pretrained = next(line for line in lines if line.startswith("| pretrained"))
    baseline = next(line for line in lines if line.startswith("| per-camera mean"))
    assert "| 3.90 (camera head 4.50) |" in pretrained
    assert "| 19.57 |" in baseline
    assert not any(line.startswith("| random weights") for line in lines)  # no such metrics, no row
