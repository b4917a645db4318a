//! The little linear algebra the renderer needs: affine transforms for instances and the
//! camera's view-projection matrix.

/// An affine transform stored as three rows `[linear | translation]`, the GPU instance layout.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Affine {
    pub rows: [[f32; 4]; 3],
}

impl Affine {
    pub const IDENTITY: Affine = Affine {
        rows: [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ],
    };

    pub fn translation(t: [f32; 3]) -> Affine {
        let mut a = Affine::IDENTITY;
        a.rows[0][3] = t[0];
        a.rows[1][3] = t[1];
        a.rows[2][3] = t[2];
        a
    }

    pub fn scale(s: [f32; 3]) -> Affine {
        let mut a = Affine::IDENTITY;
        a.rows[0][0] = s[0];
        a.rows[1][1] = s[1];
        a.rows[2][2] = s[2];
        a
    }

    pub fn rotation_z(angle: f32) -> Affine {
        let (s, c) = angle.sin_cos();
        Affine {
            rows: [[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]],
        }
    }

    pub fn rotation_x(angle: f32) -> Affine {
        let (s, c) = angle.sin_cos();
        Affine {
            rows: [[1.0, 0.0, 0.0, 0.0], [0.0, c, -s, 0.0], [0.0, s, c, 0.0]],
        }
    }

    pub fn rotation_y(angle: f32) -> Affine {
        let (s, c) = angle.sin_cos();
        Affine {
            rows: [[c, 0.0, s, 0.0], [0.0, 1.0, 0.0, 0.0], [-s, 0.0, c, 0.0]],
        }
    }

    /// Translation, then rotation about z, then scale: `T · Rz · S`.
    pub fn trs(t: [f32; 3], yaw: f32, s: [f32; 3]) -> Affine {
        Affine::translation(t)
            .then(&Affine::rotation_z(yaw))
            .then(&Affine::scale(s))
    }

    /// `self · rhs`: apply `rhs` first, then `self`.
    pub fn then(&self, rhs: &Affine) -> Affine {
        let mut out = [[0.0f32; 4]; 3];
        for (r, out_row) in out.iter_mut().enumerate() {
            for (c, out_value) in out_row.iter_mut().enumerate() {
                let mut v = self.rows[r][0] * rhs.rows[0][c]
                    + self.rows[r][1] * rhs.rows[1][c]
                    + self.rows[r][2] * rhs.rows[2][c];
                if c == 3 {
                    v += self.rows[r][3];
                }
                *out_value = v;
            }
        }
        Affine { rows: out }
    }

    pub fn transform_point(&self, p: [f32; 3]) -> [f32; 3] {
        let r = &self.rows;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + r[0][3],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + r[1][3],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + r[2][3],
        ]
    }
}

/// Column-major 4×4 matrix (WGSL `mat4x4<f32>` layout).
pub type Mat4 = [[f32; 4]; 4];

fn normalize(v: [f32; 3]) -> [f32; 3] {
    let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-12);
    [v[0] / len, v[1] / len, v[2] / len]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The camera's axes in world coordinates: (forward, right, up).
pub fn camera_axes(yaw: f32, pitch: f32) -> ([f32; 3], [f32; 3], [f32; 3]) {
    let (sy, cy) = yaw.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let forward = [cp * cy, cp * sy, sp];
    // Yaw-only right vector stays defined even when looking straight down.
    let right = [sy, -cy, 0.0];
    let up = cross(right, forward);
    (forward, right, normalize(up))
}

/// World-to-clip matrix for a camera at `eye` with the given heading, tilt and horizontal
/// field of view; wgpu's clip depth range [0, 1].
pub fn view_projection(
    eye: [f32; 3],
    yaw: f32,
    pitch: f32,
    hfov_rad: f32,
    aspect_w_over_h: f32,
    near_m: f32,
    far_m: f32,
) -> Mat4 {
    let (forward, right, up) = camera_axes(yaw, pitch);
    // Camera space: x right, y up, -z forward.
    let back = [-forward[0], -forward[1], -forward[2]];
    let view_rows = [
        [right[0], right[1], right[2], -dot(right, eye)],
        [up[0], up[1], up[2], -dot(up, eye)],
        [back[0], back[1], back[2], -dot(back, eye)],
    ];
    let fx = 1.0 / (hfov_rad * 0.5).tan();
    let fy = fx * aspect_w_over_h;
    let a = far_m / (near_m - far_m);
    let b = near_m * far_m / (near_m - far_m);
    // clip = P · V, P rows: [fx 0 0 0], [0 fy 0 0], [0 0 a b], [0 0 -1 0].
    let mut clip_rows = [[0.0f32; 4]; 4];
    for c in 0..4 {
        clip_rows[0][c] = fx * view_rows[0][c];
        clip_rows[1][c] = fy * view_rows[1][c];
        clip_rows[2][c] = a * view_rows[2][c] + if c == 3 { b } else { 0.0 };
        clip_rows[3][c] = -view_rows[2][c];
    }
    let mut columns = [[0.0f32; 4]; 4];
    for (r, row) in clip_rows.iter().enumerate() {
        for (c, value) in row.iter().enumerate() {
            columns[c][r] = *value;
        }
    }
    columns
}

#[cfg(test)]
mod tests {
    use super::*;

    fn apply(m: &Mat4, p: [f32; 3]) -> [f32; 4] {
        let mut out = [0.0; 4];
        for (r, o) in out.iter_mut().enumerate() {
            *o = m[0][r] * p[0] + m[1][r] * p[1] + m[2][r] * p[2] + m[3][r];
        }
        out
    }

    #[test]
    fn point_ahead_projects_to_centre_and_depth_in_range() {
        let m = view_projection([1.0, 2.0, 1.41], 0.7, 0.0, 1.5, 1.0, 0.05, 50.0);
        let (f, _, _) = camera_axes(0.7, 0.0);
        let p = [1.0 + 3.0 * f[0], 2.0 + 3.0 * f[1], 1.41 + 3.0 * f[2]];
        let c = apply(&m, p);
        assert!((c[0] / c[3]).abs() < 1e-5 && (c[1] / c[3]).abs() < 1e-5);
        let depth = c[2] / c[3];
        assert!(depth > 0.0 && depth < 1.0, "depth {depth}");
    }

    #[test]
    fn right_of_camera_is_positive_ndc_x() {
        let m = view_projection([0.0, 0.0, 1.0], 0.0, 0.0, 1.5, 1.0, 0.05, 50.0);
        // Looking along +x, the right-hand side is -y.
        let c = apply(&m, [3.0, -1.0, 1.0]);
        assert!(c[0] / c[3] > 0.1);
        let c = apply(&m, [3.0, 0.0, 2.0]);
        assert!(c[1] / c[3] > 0.1, "above the eye is positive ndc y");
    }

    #[test]
    fn then_composes_right_to_left() {
        let t = Affine::translation([1.0, 0.0, 0.0])
            .then(&Affine::rotation_z(std::f32::consts::FRAC_PI_2));
        let p = t.transform_point([1.0, 0.0, 0.0]);
        assert!((p[0] - 1.0).abs() < 1e-6 && (p[1] - 1.0).abs() < 1e-6);
    }
}
