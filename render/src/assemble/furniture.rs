//! Receptacle bodies: the composite of boxes each furniture kind is drawn as, and its
//! moving doors and drawer fronts.

use super::*;

pub(super) fn receptacle_body(r: &ReceptacleView, p: &mut Parts) {
    let (hx, hy, hz) = half_extents(r);
    let rgb = r.rgb;
    match r.kind.as_str() {
        "table" | "desk" | "coffee_table" | "dining_table" => {
            let top = if r.kind == "coffee_table" { 0.06 } else { 0.04 };
            p.cuboid([-hx, -hy, hz - top], [hx, hy, hz], rgb);
            let leg = 0.035_f32.min(hx * 0.3).min(hy * 0.3);
            let legs = shade(rgb, 0.75);
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    let cx = sx * (hx - leg * 1.5);
                    let cy = sy * (hy - leg * 1.5);
                    p.cuboid(
                        [cx - leg, cy - leg, -hz],
                        [cx + leg, cy + leg, hz - top],
                        legs,
                    );
                }
            }
            if r.kind == "desk" {
                p.cuboid(
                    [-hx + 0.05, hy * 0.3, -hz * 0.1],
                    [hx - 0.05, hy - 0.05, hz - top],
                    legs,
                );
            }
        }
        "chair" => {
            let seat_z = -hz + (2.0 * hz) * 0.5;
            p.cuboid([-hx, -hy, seat_z - 0.05], [hx, hy, seat_z], rgb);
            let legs = shade(rgb, 0.7);
            let leg = 0.02_f32.min(hx * 0.2);
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    let cx = sx * (hx - leg * 1.5);
                    let cy = sy * (hy - leg * 1.5);
                    p.cuboid(
                        [cx - leg, cy - leg, -hz],
                        [cx + leg, cy + leg, seat_z - 0.05],
                        legs,
                    );
                }
            }
            p.cuboid([-hx, -hy, seat_z], [-hx + 0.04, hy, hz], shade(rgb, 0.9));
        }
        "sofa" => {
            let height = 2.0 * hz;
            let base_top = -hz + 0.45 * height;
            let seat_top = -hz + 0.58 * height;
            let arm_top = -hz + 0.72 * height;
            let back_depth = (0.45 * hx).min(0.25);
            let arm = (0.12 * hy).clamp(0.08, 0.18);
            p.cuboid([-hx, -hy, -hz + 0.06], [hx, hy, base_top], rgb);
            p.cuboid(
                [-hx, -hy, -hz + 0.06],
                [-hx + back_depth, hy, hz],
                shade(rgb, 0.92),
            );
            for sy in [-1.0, 1.0] {
                let (y0, y1) = if sy < 0.0 {
                    (-hy, -hy + arm)
                } else {
                    (hy - arm, hy)
                };
                p.cuboid([-hx, y0, -hz + 0.06], [hx, y1, arm_top], shade(rgb, 0.88));
            }
            // Two or three seat cushions, a little lighter, with a visible gap.
            let inner = 2.0 * (hy - arm);
            let count = (inner / 0.7).round().clamp(1.0, 3.0) as usize;
            let width = inner / count as f32;
            for i in 0..count {
                let y0 = -hy + arm + i as f32 * width + 0.01;
                p.cuboid(
                    [-hx + back_depth, y0, base_top],
                    [hx, y0 + width - 0.02, seat_top],
                    shade(rgb, 1.18),
                );
            }
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    let cx = sx * (hx - 0.05);
                    let cy = sy * (hy - 0.05);
                    p.cuboid(
                        [cx - 0.025, cy - 0.025, -hz],
                        [cx + 0.025, cy + 0.025, -hz + 0.06],
                        DARK_TRIM,
                    );
                }
            }
        }
        "tv_stand" => {
            p.cuboid([-hx, -hy, -hz + 0.05], [hx, hy, hz], rgb);
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    let cx = sx * (hx - 0.04);
                    let cy = sy * (hy - 0.04);
                    p.cuboid(
                        [cx - 0.02, cy - 0.02, -hz],
                        [cx + 0.02, cy + 0.02, -hz + 0.05],
                        DARK_TRIM,
                    );
                }
            }
            let panel = shade(rgb, 1.35);
            p.cuboid(
                [hx, -hy + 0.03, -hz + 0.09],
                [hx + 0.01, -0.015, hz - 0.05],
                panel,
            );
            p.cuboid(
                [hx, 0.015, -hz + 0.09],
                [hx + 0.01, hy - 0.03, hz - 0.05],
                panel,
            );
            // The television at the back of the top.
            let screen_w = hy * 0.85;
            let screen_h = (screen_w * 1.1).min(0.6);
            p.cuboid(
                [-hx + 0.03, -0.05, hz],
                [-hx + 0.08, 0.05, hz + 0.08],
                DARK_TRIM,
            );
            p.cuboid(
                [-hx + 0.05, -screen_w, hz + 0.08],
                [-hx + 0.09, screen_w, hz + 0.08 + screen_h],
                [22, 22, 26],
            );
            p.cuboid(
                [-hx + 0.09, -screen_w + 0.02, hz + 0.1],
                [-hx + 0.092, screen_w - 0.02, hz + 0.06 + screen_h],
                [34, 44, 66],
            );
        }
        "cabinet" | "fridge" => hollow_box_body(r, p, hx, hy, hz),
        "drawer" | "nightstand" | "dresser" => {
            // Carcass set back by the front thickness, drawer fronts are dynamic or static.
            p.cuboid([-hx, -hy, -hz + 0.04], [hx - 0.02, hy, hz], rgb);
            p.cuboid(
                [-hx + 0.02, -hy + 0.02, -hz],
                [hx - 0.04, hy - 0.02, -hz + 0.04],
                DARK_TRIM,
            );
            if !r.articulated {
                drawer_fronts(r, p, hx, hy, hz, false);
            }
        }
        "counter" | "sink" => {
            let top = 0.04;
            p.cuboid([-hx, -hy, -hz + 0.1], [hx - 0.03, hy, hz - top], rgb);
            p.cuboid([-hx, -hy, -hz], [hx - 0.08, hy, -hz + 0.1], DARK_TRIM);
            let stone = if r.kind == "sink" {
                [190, 190, 194]
            } else {
                [206, 200, 188]
            };
            p.cuboid([-hx, -hy, hz - top], [hx, hy, hz], stone);
            let doors = ((2.0 * hy) / 0.6).round().max(1.0) as usize;
            let door_w = 2.0 * hy / doors as f32;
            let door_rgb = shade(rgb, 1.12);
            for i in 0..doors {
                let y0 = -hy + i as f32 * door_w + 0.012;
                let y1 = y0 + door_w - 0.024;
                p.cuboid(
                    [hx - 0.03, y0, -hz + 0.12],
                    [hx - 0.01, y1, hz - top - 0.02],
                    door_rgb,
                );
                let knob_y = if i % 2 == 0 { y1 - 0.05 } else { y0 + 0.05 };
                p.cuboid(
                    [hx - 0.01, knob_y - 0.01, hz - top - 0.2],
                    [hx + 0.01, knob_y + 0.01, hz - top - 0.08],
                    METAL,
                );
            }
            if r.kind == "sink" {
                let bx = (hx * 0.55).min(0.25);
                let by = (hy * 0.6).min(0.35);
                p.cuboid([-bx * 0.6, -by, hz], [bx, by, hz + 0.005], [120, 124, 130]);
                p.cuboid(
                    [-bx * 0.6 + 0.03, -by + 0.03, hz + 0.005],
                    [bx - 0.03, by - 0.03, hz + 0.007],
                    [86, 90, 96],
                );
                let fx = -hx + 0.08;
                p.upright(Mesh::Cylinder, [fx, 0.0], hz, hz + 0.28, 0.018, METAL);
                p.add(
                    Mesh::Cylinder,
                    Affine::translation([fx + 0.09, 0.0, hz + 0.28])
                        .then(&Affine::rotation_y(std::f32::consts::FRAC_PI_2))
                        .then(&Affine::scale([0.015, 0.015, 0.1])),
                    METAL,
                );
            }
        }
        "shelf" | "bookshelf" => {
            let t = 0.025;
            let wood = rgb;
            p.cuboid([-hx, -hy, -hz], [-hx + t, hy, hz], shade(wood, 0.8));
            p.cuboid([-hx, -hy, -hz], [hx, -hy + t, hz], wood);
            p.cuboid([-hx, hy - t, -hz], [hx, hy, hz], wood);
            let boards = ((2.0 * hz) / 0.4).round().clamp(2.0, 6.0) as usize;
            for i in 0..=boards {
                let z = -hz + i as f32 * (2.0 * hz - t) / boards as f32;
                p.cuboid([-hx, -hy, z], [hx, hy, z + t], shade(wood, 1.08));
            }
        }
        "bed" => {
            let height = 2.0 * hz;
            let frame_top = -hz + 0.45 * height;
            p.cuboid([-hx, -hy, -hz], [hx, hy, frame_top], rgb);
            p.cuboid(
                [-hx + 0.03, -hy + 0.03, frame_top],
                [hx - 0.03, hy - 0.03, hz],
                [235, 232, 224],
            );
            p.cuboid([-hx - 0.05, -hy, -hz], [-hx, hy, hz + 0.5], shade(rgb, 0.8));
            p.cuboid(
                [-hx + 0.1, -hy * 0.8, hz],
                [-hx + 0.4, hy * 0.8, hz + 0.1],
                [245, 245, 245],
            );
            p.cuboid(
                [-hx * 0.1, -hy - 0.01, hz - 0.12],
                [hx + 0.01, hy + 0.01, hz + 0.02],
                shade(rgb, 1.4),
            );
        }
        _ => p.cuboid([-hx, -hy, -hz], [hx, hy, hz], rgb),
    }
    if matches!(r.kind.as_str(), "cabinet" | "fridge") && !r.articulated {
        doors(r, p, hx, hy, hz, false);
    }
}

/// Cabinets and fridges: an open-fronted carcass with a darker interior and shelves, so that an
/// open door reveals something.
pub(super) fn hollow_box_body(r: &ReceptacleView, p: &mut Parts, hx: f32, hy: f32, hz: f32) {
    let t = 0.03;
    let front = hx - 0.025;
    let shell = r.rgb;
    let inside = if r.kind == "fridge" {
        [205, 215, 222]
    } else {
        INTERIOR
    };
    let base = if r.kind == "fridge" {
        -hz + 0.05
    } else {
        -hz + 0.08
    };
    p.cuboid([-hx, -hy, base], [-hx + t, hy, hz], shell);
    p.cuboid([-hx, -hy, base], [front, -hy + t, hz], shell);
    p.cuboid([-hx, hy - t, base], [front, hy, hz], shell);
    p.cuboid([-hx, -hy, hz - t], [front, hy, hz], shell);
    p.cuboid([-hx, -hy, base], [front, hy, base + t], shell);
    p.cuboid(
        [-hx + t, -hy + t, base + t],
        [-hx + t + 0.002, hy - t, hz - t],
        inside,
    );
    p.cuboid(
        [-hx + t, -hy + t, -hz],
        [front - 0.04, hy - t, base],
        DARK_TRIM,
    );
    let shelves = if r.kind == "fridge" { 3 } else { 1 };
    for i in 1..=shelves {
        let z = base + i as f32 * (hz - base) * 2.0 / (shelves as f32 + 1.0) - (hz - base) * 0.0;
        let z = z.min(hz - 0.1);
        p.cuboid(
            [-hx + t, -hy + t, z],
            [front - 0.03, hy - t, z + 0.015],
            inside,
        );
    }
}

/// Height (in the receptacle frame) between a fridge's lower door and its freezer door: 68%
/// of the way from the doors' base to the top. The doors and the seam strip both use it.
pub(super) fn fridge_split(base: f32, hz: f32) -> f32 {
    base + (hz - base) * 0.68
}

/// Door leaves for cabinets (two, hinged at the outer edges) and fridges (freezer + main door,
/// hinged on the right). Open doors swing out by about 100 degrees.
pub(super) fn doors(r: &ReceptacleView, p: &mut Parts, hx: f32, hy: f32, hz: f32, open: bool) {
    let thickness = 0.025;
    let angle = if open { 1.75 } else { 0.0 };
    let fridge = r.kind == "fridge";
    let base = if fridge { -hz + 0.05 } else { -hz + 0.08 };
    let door_rgb = if fridge {
        shade(r.rgb, 0.97)
    } else {
        shade(r.rgb, 1.1)
    };
    // (hinge y, door width sign towards the free edge, z0, z1)
    let leaves: Vec<(f32, f32, f32, f32)> = if fridge {
        let split = fridge_split(base, hz);
        vec![(hy, -1.0, base, split - 0.01), (hy, -1.0, split + 0.01, hz)]
    } else {
        vec![(-hy, 1.0, base, hz), (hy, -1.0, base, hz)]
    };
    let width_each = if fridge { 2.0 * hy } else { hy };
    for (hinge_y, towards, z0, z1) in leaves {
        // Door in hinge frame: spans local y from 0 to towards·width, x from -thickness to 0.
        let swing = if towards > 0.0 { -angle } else { angle };
        let hinge = Affine::translation([hx, hinge_y, 0.0]).then(&Affine::rotation_z(swing));
        let w = width_each - 0.006;
        let (ya, yb) = if towards > 0.0 {
            (0.003, w)
        } else {
            (-w, -0.003)
        };
        let leaf_min = [-thickness, ya, z0 + 0.005];
        let leaf_max = [0.0, yb, z1 - 0.005];
        let centre = [
            (leaf_min[0] + leaf_max[0]) * 0.5,
            (leaf_min[1] + leaf_max[1]) * 0.5,
            (leaf_min[2] + leaf_max[2]) * 0.5,
        ];
        let half = [
            (leaf_max[0] - leaf_min[0]) * 0.5,
            (leaf_max[1] - leaf_min[1]) * 0.5,
            (leaf_max[2] - leaf_min[2]) * 0.5,
        ];
        p.add(
            Mesh::Cube,
            hinge
                .then(&Affine::translation(centre))
                .then(&Affine::scale(half)),
            door_rgb,
        );
        // Handle near the free edge, on the outside face.
        let handle_y = towards * (w - 0.06);
        let (hz0, hz1) = if fridge {
            (z0 + (z1 - z0) * 0.3, z0 + (z1 - z0) * 0.7)
        } else {
            (z1 - 0.25_f32.min((z1 - z0) * 0.4), z1 - 0.08)
        };
        let handle_rgb = if fridge { [110, 112, 118] } else { METAL };
        p.add(
            Mesh::Cube,
            hinge
                .then(&Affine::translation([0.02, handle_y, (hz0 + hz1) * 0.5]))
                .then(&Affine::scale([0.012, 0.012, (hz1 - hz0) * 0.5])),
            handle_rgb,
        );
    }
    if !open {
        // A dark strip just behind the seam between closed leaves: the seam still shows, the
        // contents do not (sim's visibility treats a closed cabinet as solid).
        let (strip_min, strip_max) = if fridge {
            let split = fridge_split(base, hz);
            (
                [hx - 0.03, -hy, split - 0.02],
                [hx - 0.025, hy, split + 0.02],
            )
        } else {
            ([hx - 0.03, -0.015, base], [hx - 0.025, 0.015, hz])
        };
        p.cuboid(strip_min, strip_max, DARK_TRIM);
    }
}

/// Chest-of-drawers fronts; when open the top drawer slides out as a box.
pub(super) fn drawer_fronts(
    r: &ReceptacleView,
    p: &mut Parts,
    hx: f32,
    hy: f32,
    hz: f32,
    open: bool,
) {
    let count = ((2.0 * hz) / 0.25).round().clamp(1.0, 5.0) as usize;
    let z0 = -hz + 0.05;
    let pitch = (hz - z0) / count as f32;
    let front_rgb = shade(r.rgb, 1.12);
    for i in 0..count {
        let top = hz - i as f32 * pitch - 0.006;
        let bottom = top - pitch + 0.012;
        let out = if open && i == 0 {
            (2.0 * hx) * 0.7
        } else {
            0.0
        };
        let x = hx + out;
        p.cuboid(
            [x - 0.025, -hy + 0.01, bottom],
            [x, hy - 0.01, top],
            front_rgb,
        );
        p.cuboid(
            [x, -0.06, (top + bottom) * 0.5 - 0.012],
            [x + 0.02, 0.06, (top + bottom) * 0.5 + 0.012],
            METAL,
        );
        if out > 0.0 {
            // The pulled-out drawer: sides, bottom and back, and the dark slot it came out of.
            let depth = 2.0 * hx - 0.06;
            let x_back = x - 0.025 - depth;
            let (y0, y1) = (-hy + 0.04, hy - 0.04);
            p.cuboid(
                [x_back, y0, bottom],
                [x - 0.025, y0 + 0.015, top - 0.02],
                shade(r.rgb, 0.95),
            );
            p.cuboid(
                [x_back, y1 - 0.015, bottom],
                [x - 0.025, y1, top - 0.02],
                shade(r.rgb, 0.95),
            );
            p.cuboid(
                [x_back, y0, bottom],
                [x - 0.025, y1, bottom + 0.012],
                shade(r.rgb, 0.8),
            );
            p.cuboid(
                [x_back, y0, bottom],
                [x_back + 0.015, y1, top - 0.02],
                shade(r.rgb, 0.95),
            );
            p.cuboid(
                [hx - 0.02, -hy + 0.01, bottom],
                [hx - 0.015, hy - 0.01, top],
                DARK_TRIM,
            );
        }
    }
}

pub(super) fn receptacle_moving_parts(r: &ReceptacleView, p: &mut Parts) {
    if !r.articulated {
        return;
    }
    let (hx, hy, hz) = half_extents(r);
    match r.kind.as_str() {
        "cabinet" | "fridge" => doors(r, p, hx, hy, hz, r.is_open),
        "drawer" | "nightstand" | "dresser" => drawer_fronts(r, p, hx, hy, hz, r.is_open),
        _ => {}
    }
}
