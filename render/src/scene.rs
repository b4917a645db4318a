//! Plain-data description of what the camera sees: rooms, receptacles, objects and the camera
//! pose. The renderer knows nothing of `sim`; the actors convert `sim::World` into these.
//!
//! Conventions: metres, z up, right-handed, yaw in radians about +z (yaw 0 looks along +x,
//! yaw π/2 along +y).

/// One frame's worth of scene state for one env.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SceneView {
    pub rooms: Vec<RoomView>,
    /// Explicit wall boxes (with gaps for doors). Empty: every room gets four closed walls
    /// and, since nothing shows through them, only the camera's room is drawn. Non-empty:
    /// these walls replace the per-room ones and every room is drawn (doors connect them).
    pub walls: Vec<WallView>,
    pub receptacles: Vec<ReceptacleView>,
    pub objects: Vec<ObjectView>,
    pub camera: CameraView,
}

/// An axis-aligned wall box, metres; coloured like the room containing its centre.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WallView {
    pub centre: [f32; 3],
    pub half_extents: [f32; 3],
}

/// An axis-aligned room: floor rectangle, a ceiling at `wall_height` and, unless the scene
/// lists its own walls, four walls drawn just inside the rectangle (so rooms that share a wall
/// do not z-fight).
#[derive(Clone, Debug, PartialEq)]
pub struct RoomView {
    pub name: String,
    /// Floor rectangle corner with the smallest x and y, metres.
    pub min_xy: [f32; 2],
    /// Floor rectangle corner with the largest x and y, metres.
    pub max_xy: [f32; 2],
    pub wall_height: f32,
    pub floor_rgb: [u8; 3],
    pub wall_rgb: [u8; 3],
}

impl RoomView {
    /// A room whose floor and wall colours are picked from its name (kitchen tiles, wooden
    /// living-room floor, ...), for callers that have no colours of their own.
    pub fn with_default_colours(name: &str, min_xy: [f32; 2], max_xy: [f32; 2]) -> RoomView {
        let lower = name.to_ascii_lowercase();
        let (floor_rgb, wall_rgb) = if lower.contains("kitchen") {
            ([196, 196, 188], [226, 220, 200])
        } else if lower.contains("bath") {
            ([170, 190, 200], [215, 225, 228])
        } else if lower.contains("bed") {
            ([150, 120, 96], [206, 200, 222])
        } else if lower.contains("dining") {
            ([140, 104, 74], [230, 214, 190])
        } else {
            ([160, 122, 86], [224, 218, 206])
        };
        RoomView {
            name: name.to_string(),
            min_xy,
            max_xy,
            wall_height: 2.6,
            floor_rgb,
            wall_rgb,
        }
    }
}

/// A piece of furniture (or fixture) objects rest on or in.
///
/// Local frame: origin at the bounding-box centre, local +x is the FRONT (doors, drawer fronts,
/// the side one sits on a sofa from), local y runs across the width, z up. `yaw` rotates the
/// local frame about +z, so the front faces `(cos yaw, sin yaw)`.
#[derive(Clone, Debug, PartialEq)]
pub struct ReceptacleView {
    pub name: String,
    /// "table", "counter", "sofa", "tv_stand", "cabinet", "sink", "fridge", "drawer", "chair",
    /// "shelf", "bed", "coffee_table", "desk"; anything else is drawn as a plain box.
    pub kind: String,
    /// Bounding-box centre, metres (z is half the height for furniture on the floor).
    pub centre: [f32; 3],
    /// Half sizes along local x (depth, front to back), y (width) and z (height), metres.
    pub half_extents: [f32; 3],
    pub yaw: f32,
    /// Has doors or drawers that `open` / `close` move.
    pub articulated: bool,
    pub is_open: bool,
    /// Main material colour; trims and handles are derived from it.
    pub rgb: [u8; 3],
}

impl ReceptacleView {
    /// A plausible material colour for a receptacle kind, for callers without one.
    pub fn default_rgb(kind: &str) -> [u8; 3] {
        match kind {
            "table" | "coffee_table" | "desk" | "chair" => [132, 88, 52],
            "counter" => [110, 120, 132],
            "sofa" => [70, 96, 150],
            "tv_stand" => [60, 60, 66],
            "cabinet" => [150, 110, 70],
            "sink" => [200, 200, 205],
            "fridge" => [232, 234, 236],
            "drawer" => [176, 140, 96],
            "shelf" => [160, 120, 80],
            "bed" => [120, 90, 70],
            _ => [150, 150, 150],
        }
    }
}

/// A movable object, drawn with a shape per category.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectView {
    /// Caller's id, reported back by the pixel-count and Set-of-Marks APIs.
    pub id: u32,
    /// One of the paper's categories: basket, bowl, cup, casserole, cushion, dumbbell, jug,
    /// towel, hat, plate, shoe, toy, vase, teapot; anything else is drawn as a small box.
    pub category: String,
    pub rgb: [u8; 3],
    /// Size multiplier on the category's base size (e.g. 0.7 small, 1.4 large).
    pub scale: f32,
    /// Centre of the object's footprint at its base, metres (z = the surface it rests on).
    pub position: [f32; 3],
    pub yaw: f32,
    /// Held by the robot: drawn in front of and below the camera, ignoring `position`.
    pub held: bool,
}

/// The robot's head camera. The horizontal field of view belongs to the renderer config.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraView {
    /// Eye position, metres (Spot's camera is about 1.41 m above the floor).
    pub eye: [f32; 3],
    /// Heading about +z, radians.
    pub yaw: f32,
    /// Tilt, radians; negative looks down.
    pub pitch: f32,
}

impl Default for CameraView {
    fn default() -> CameraView {
        CameraView {
            eye: [0.0, 0.0, 1.41],
            yaw: 0.0,
            pitch: -0.35,
        }
    }
}

impl SceneView {
    /// A living room with a kitchen corner: table, cabinet, fridge, sofa and coloured objects.
    /// Used by `askact render-scene`, the bench and tests.
    pub fn demo() -> SceneView {
        let receptacle =
            |name: &str, kind: &str, centre: [f32; 3], half_extents: [f32; 3], yaw: f32| {
                ReceptacleView {
                    name: name.to_string(),
                    kind: kind.to_string(),
                    centre,
                    half_extents,
                    yaw,
                    articulated: matches!(kind, "cabinet" | "fridge" | "drawer"),
                    is_open: false,
                    rgb: ReceptacleView::default_rgb(kind),
                }
            };
        let object =
            |id: u32, category: &str, rgb: [u8; 3], scale: f32, position: [f32; 3]| ObjectView {
                id,
                category: category.to_string(),
                rgb,
                scale,
                position,
                yaw: 0.3 * id as f32,
                held: false,
            };
        let pi = std::f32::consts::PI;
        let mut fridge = receptacle(
            "fridge",
            "fridge",
            [4.2, 3.3, 0.9],
            [0.35, 0.4, 0.9],
            -pi / 2.0,
        );
        fridge.is_open = true;
        let mut cabinet = receptacle(
            "blue cabinet",
            "cabinet",
            [2.6, 3.55, 0.5],
            [0.22, 0.5, 0.5],
            -pi / 2.0,
        );
        cabinet.rgb = [60, 90, 160];
        SceneView {
            walls: Vec::new(),
            rooms: vec![
                RoomView::with_default_colours("living room", [0.0, 0.0], [5.0, 4.0]),
                RoomView::with_default_colours("bedroom", [5.0, 0.0], [9.0, 4.0]),
            ],
            receptacles: vec![
                receptacle(
                    "dining table",
                    "table",
                    [2.9, 1.5, 0.38],
                    [0.45, 0.7, 0.38],
                    0.0,
                ),
                cabinet,
                fridge,
                receptacle("sofa", "sofa", [4.45, 1.2, 0.42], [0.45, 1.0, 0.42], pi),
                receptacle(
                    "kitchen counter",
                    "counter",
                    [1.0, 3.68, 0.46],
                    [0.3, 0.8, 0.46],
                    -pi / 2.0,
                ),
                receptacle("chair", "chair", [2.2, 1.35, 0.45], [0.22, 0.22, 0.45], 0.0),
            ],
            objects: vec![
                object(1, "cup", [200, 30, 30], 1.0, [2.75, 1.2, 0.76]),
                object(2, "bowl", [40, 160, 60], 1.0, [2.95, 1.75, 0.76]),
                object(3, "vase", [220, 110, 170], 1.0, [3.1, 1.35, 0.76]),
                object(4, "teapot", [230, 200, 40], 1.0, [2.6, 3.5, 1.0]),
                object(5, "cushion", [230, 200, 40], 1.0, [4.4, 1.55, 0.6]),
                object(6, "toy", [40, 60, 200], 1.0, [4.35, 0.8, 0.6]),
                object(7, "jug", [240, 130, 30], 1.0, [1.1, 3.55, 0.92]),
                object(8, "plate", [240, 240, 240], 1.0, [0.8, 3.6, 0.92]),
                object(9, "shoe", [20, 20, 20], 1.0, [3.6, 2.4, 0.0]),
                object(10, "basket", [150, 100, 50], 1.0, [1.6, 2.6, 0.0]),
            ],
            camera: CameraView {
                eye: [0.6, 0.6, 1.41],
                yaw: 0.62,
                pitch: -0.38,
            },
        }
    }
}
