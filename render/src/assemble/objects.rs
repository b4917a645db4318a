//! Object categories as composites of primitive meshes.

use super::*;

pub(super) fn object_parts(
    scene: &SceneView,
    o: &ObjectView,
    index: usize,
    out: &mut InstanceList,
) {
    let scale = if o.scale.is_finite() && o.scale > 0.0 {
        o.scale
    } else {
        1.0
    };
    let world_from_object = if o.held {
        // In the gripper: ahead of and below the eye, turned with the camera.
        let cam = &scene.camera;
        let (forward, _, up) = camera_axes(cam.yaw, cam.pitch);
        let at = [
            cam.eye[0] + 0.55 * forward[0] - 0.32 * up[0],
            cam.eye[1] + 0.55 * forward[1] - 0.32 * up[1],
            cam.eye[2] + 0.55 * forward[2] - 0.32 * up[2],
        ];
        Affine::trs(at, cam.yaw + o.yaw, [scale; 3])
    } else {
        Affine::trs(o.position, o.yaw, [scale; 3])
    };
    let mut p = Parts {
        out,
        world_from_local: world_from_object,
        tag: index as u32 + 1,
    };
    let c = o.rgb;
    let dark = shade(c, 0.72);
    let light = shade(c, 1.15);
    let upright_ring = Affine::rotation_x(std::f32::consts::FRAC_PI_2);
    match o.category.as_str() {
        "cup" | "mug" => {
            p.add(
                Mesh::Frustum,
                Affine::translation([0.0, 0.0, 0.05])
                    .then(&Affine::rotation_x(std::f32::consts::PI))
                    .then(&Affine::scale([0.045, 0.045, 0.05])),
                c,
            );
            p.add(
                Mesh::Torus,
                Affine::translation([0.045, 0.0, 0.055])
                    .then(&upright_ring)
                    .then(&Affine::scale([0.027, 0.027, 0.08])),
                dark,
            );
        }
        "bowl" => {
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.0, 0.012, 0.04, dark);
            p.add(
                Mesh::Bowl,
                Affine::translation([0.0, 0.0, 0.07]).then(&Affine::scale([0.09, 0.09, 0.065])),
                c,
            );
        }
        "plate" => {
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.0, 0.014, 0.12, c);
            p.add(
                Mesh::Torus,
                Affine::translation([0.0, 0.0, 0.014]).then(&Affine::scale([0.11, 0.11, 0.05])),
                dark,
            );
        }
        "casserole" | "pot" => {
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.0, 0.1, 0.12, c);
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.1, 0.115, 0.125, dark);
            p.ellipsoid([0.0, 0.0, 0.125], [0.02, 0.02, 0.018], dark);
            for sy in [-1.0, 1.0] {
                p.cuboid([-0.025, sy * 0.12, 0.075], [0.025, sy * 0.15, 0.09], dark);
            }
        }
        "cushion" | "pillow" => {
            p.ellipsoid([0.0, 0.0, 0.07], [0.2, 0.2, 0.07], c);
            p.cuboid([-0.15, -0.15, 0.02], [0.15, 0.15, 0.115], light);
        }
        "dumbbell" => {
            let along_y = Affine::rotation_x(std::f32::consts::FRAC_PI_2);
            p.add(
                Mesh::Cylinder,
                Affine::translation([0.0, 0.0, 0.055])
                    .then(&along_y)
                    .then(&Affine::scale([0.014, 0.014, 0.13])),
                METAL,
            );
            for sy in [-1.0, 1.0] {
                p.add(
                    Mesh::Cylinder,
                    Affine::translation([0.0, sy * 0.1, 0.055])
                        .then(&along_y)
                        .then(&Affine::scale([0.055, 0.055, 0.03])),
                    c,
                );
            }
        }
        "jug" | "pitcher" => {
            p.upright(Mesh::Frustum, [0.0, 0.0], 0.0, 0.2, 0.07, c);
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.2, 0.23, 0.04, c);
            p.add(
                Mesh::Frustum,
                Affine::translation([0.045, 0.0, 0.215])
                    .then(&Affine::rotation_y(1.2))
                    .then(&Affine::scale([0.02, 0.02, 0.03])),
                c,
            );
            p.add(
                Mesh::Torus,
                Affine::translation([-0.06, 0.0, 0.13])
                    .then(&upright_ring)
                    .then(&Affine::scale([0.04, 0.055, 0.1])),
                dark,
            );
        }
        "towel" => {
            p.cuboid([-0.13, -0.09, 0.0], [0.13, 0.09, 0.022], c);
            p.cuboid([-0.13, -0.09, 0.022], [0.08, 0.09, 0.04], light);
            p.cuboid([-0.135, -0.09, 0.0], [-0.13, 0.09, 0.04], dark);
        }
        "hat" | "cap" => {
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.0, 0.008, 0.16, c);
            p.add(
                Mesh::Bowl,
                Affine::translation([0.0, 0.0, 0.008])
                    .then(&Affine::rotation_x(std::f32::consts::PI))
                    .then(&Affine::scale([0.09, 0.09, 0.1])),
                c,
            );
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.008, 0.03, 0.092, dark);
        }
        "shoe" => {
            let sole = if c.iter().map(|&v| v as u32).sum::<u32>() < 200 {
                [225, 225, 225]
            } else {
                DARK_TRIM
            };
            p.cuboid([-0.14, -0.045, 0.0], [0.14, 0.045, 0.018], sole);
            p.cuboid([-0.02, -0.042, 0.018], [0.12, 0.042, 0.055], c);
            p.ellipsoid([0.11, 0.0, 0.035], [0.035, 0.042, 0.025], c);
            p.cuboid([-0.14, -0.044, 0.018], [-0.02, 0.044, 0.1], c);
            p.cuboid([-0.13, -0.03, 0.07], [-0.03, 0.03, 0.101], dark);
        }
        "toy" | "teddy" => {
            p.ellipsoid([0.0, 0.0, 0.065], [0.055, 0.06, 0.065], c);
            p.ellipsoid([0.0, 0.0, 0.16], [0.045, 0.045, 0.045], c);
            for sy in [-1.0, 1.0] {
                p.ellipsoid([0.0, sy * 0.035, 0.2], [0.016, 0.016, 0.016], dark);
                p.ellipsoid([0.035, sy * 0.05, 0.02], [0.03, 0.022, 0.02], dark);
                p.ellipsoid([0.01, sy * 0.06, 0.09], [0.018, 0.03, 0.018], dark);
            }
            p.ellipsoid([0.04, 0.0, 0.155], [0.014, 0.018, 0.013], light);
        }
        "vase" => {
            p.ellipsoid([0.0, 0.0, 0.095], [0.075, 0.075, 0.095], c);
            p.add(
                Mesh::Frustum,
                Affine::translation([0.0, 0.0, 0.22])
                    .then(&Affine::rotation_x(std::f32::consts::PI))
                    .then(&Affine::scale([0.05, 0.05, 0.06])),
                c,
            );
            p.add(
                Mesh::Torus,
                Affine::translation([0.0, 0.0, 0.28]).then(&Affine::scale([0.05, 0.05, 0.08])),
                dark,
            );
        }
        "teapot" | "kettle" => {
            p.ellipsoid([0.0, 0.0, 0.075], [0.095, 0.095, 0.075], c);
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.14, 0.155, 0.05, dark);
            p.ellipsoid([0.0, 0.0, 0.165], [0.016, 0.016, 0.016], dark);
            p.add(
                Mesh::Frustum,
                Affine::translation([0.11, 0.0, 0.1])
                    .then(&Affine::rotation_y(0.8))
                    .then(&Affine::scale([0.022, 0.022, 0.05])),
                c,
            );
            p.add(
                Mesh::Torus,
                Affine::translation([-0.1, 0.0, 0.085])
                    .then(&upright_ring)
                    .then(&Affine::scale([0.045, 0.05, 0.1])),
                dark,
            );
        }
        "basket" => {
            let (hx, hy, h, t) = (0.16, 0.12, 0.13, 0.012);
            p.cuboid([-hx, -hy, 0.0], [hx, hy, t], dark);
            p.cuboid([-hx, -hy, 0.0], [hx, -hy + t, h], c);
            p.cuboid([-hx, hy - t, 0.0], [hx, hy, h], c);
            p.cuboid([-hx, -hy, 0.0], [-hx + t, hy, h], c);
            p.cuboid([hx - t, -hy, 0.0], [hx, hy, h], c);
            p.add(
                Mesh::Torus,
                Affine::translation([0.0, 0.0, h])
                    .then(&upright_ring)
                    .then(&Affine::scale([0.14, 0.12, 0.04])),
                dark,
            );
        }
        _ => p.cuboid([-0.05, -0.05, 0.0], [0.05, 0.05, 0.1], c),
    }
}
