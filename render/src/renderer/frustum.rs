//! CPU culling against the camera's view volume.

use super::*;

/// The camera's view volume as side planes, for culling objects on the CPU.
pub(super) struct Frustum {
    eye: [f32; 3],
    /// Inward unit normals of the left, right, bottom, top planes and the forward axis.
    normals: [[f32; 3]; 5],
}

impl Frustum {
    pub(super) fn new(camera: &crate::scene::CameraView, cfg: &RenderConfig) -> Frustum {
        let (f, r, u) = crate::math::camera_axes(camera.yaw, camera.pitch);
        let tan_h = (cfg.hfov_deg.to_radians() * 0.5).tan();
        let tan_v = tan_h * cfg.height as f32 / cfg.width as f32;
        let plane = |side: [f32; 3], tan: f32, sign: f32| {
            // Normal of the plane through the eye containing (f + sign·tan·side), pointing in.
            let n = [
                tan * f[0] - sign * side[0],
                tan * f[1] - sign * side[1],
                tan * f[2] - sign * side[2],
            ];
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-9);
            [n[0] / len, n[1] / len, n[2] / len]
        };
        Frustum {
            eye: camera.eye,
            normals: [
                plane(r, tan_h, -1.0),
                plane(r, tan_h, 1.0),
                plane(u, tan_v, -1.0),
                plane(u, tan_v, 1.0),
                f,
            ],
        }
    }

    /// Whether any part of the axis-aligned box may be in view (conservative).
    pub(super) fn sees_box(&self, min: [f32; 3], max: [f32; 3]) -> bool {
        let c = [
            (min[0] + max[0]) * 0.5 - self.eye[0],
            (min[1] + max[1]) * 0.5 - self.eye[1],
            (min[2] + max[2]) * 0.5 - self.eye[2],
        ];
        let e = [
            (max[0] - min[0]) * 0.5,
            (max[1] - min[1]) * 0.5,
            (max[2] - min[2]) * 0.5,
        ];
        self.normals.iter().all(|n| {
            let reach = n[0].abs() * e[0] + n[1].abs() * e[1] + n[2].abs() * e[2];
            n[0] * c[0] + n[1] * c[1] + n[2] * c[2] >= -reach
        })
    }

    pub(super) fn sees(&self, centre: [f32; 3], radius: f32) -> bool {
        let d = [
            centre[0] - self.eye[0],
            centre[1] - self.eye[1],
            centre[2] - self.eye[2],
        ];
        self.normals
            .iter()
            .all(|n| n[0] * d[0] + n[1] * d[1] + n[2] * d[2] >= -radius)
    }
}

/// The world bounding box of a static cell. Meshes span [-1, 1]³ (the torus 1.22 across), so
/// an instance's box has the transform's translation as centre and, with margin, the rows'
/// absolute sums as half extents.
pub(super) fn cell_bounds(cell: &crate::assemble::StaticCell) -> Option<([f32; 3], [f32; 3])> {
    let mut bounds: Option<([f32; 3], [f32; 3])> = None;
    for (_, instance) in cell.furniture.instances.iter().chain(&cell.shell.instances) {
        let (mut lo, mut hi) = ([0.0f32; 3], [0.0f32; 3]);
        for (axis, row) in instance.rows.iter().enumerate() {
            let half = MESH_EXTENT_MARGIN * (row[0].abs() + row[1].abs() + row[2].abs());
            lo[axis] = row[3] - half;
            hi[axis] = row[3] + half;
        }
        bounds = Some(match bounds {
            None => (lo, hi),
            Some((a, b)) => (
                [a[0].min(lo[0]), a[1].min(lo[1]), a[2].min(lo[2])],
                [b[0].max(hi[0]), b[1].max(hi[1]), b[2].max(hi[2])],
            ),
        });
    }
    bounds
}
