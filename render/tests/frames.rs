//! What the frames show, on hand-built scenes rendered by the CPU adapter.

use render::{
    CameraView, ObjectView, ReceptacleView, RenderConfig, RenderError, Renderer, RendererInitError,
    RgbPack, RoomView, SceneView,
};

fn renderer(preset: &str) -> Renderer {
    Renderer::new(&RenderConfig::preset(preset).expect("known preset")).expect("CPU adapter")
}

/// An empty 6 m × 6 m room, camera at (1, 3) looking along +x and slightly down.
fn room() -> SceneView {
    SceneView {
        walls: Vec::new(),
        rooms: vec![RoomView::with_default_colours(
            "living room",
            [0.0, 0.0],
            [6.0, 6.0],
        )],
        receptacles: Vec::new(),
        objects: Vec::new(),
        camera: CameraView {
            eye: [1.0, 3.0, 1.41],
            yaw: 0.0,
            pitch: -0.3,
        },
    }
}

fn object(id: u32, category: &str, rgb: [u8; 3], scale: f32, position: [f32; 3]) -> ObjectView {
    ObjectView {
        id,
        category: category.into(),
        rgb,
        scale,
        position,
        yaw: 0.0,
        held: false,
    }
}

fn receptacle(kind: &str, centre: [f32; 3], half_extents: [f32; 3]) -> ReceptacleView {
    ReceptacleView {
        name: kind.into(),
        kind: kind.into(),
        centre,
        half_extents,
        // Front (+x local) turned towards the camera at smaller x.
        yaw: std::f32::consts::PI,
        articulated: matches!(kind, "cabinet" | "fridge" | "drawer"),
        is_open: false,
        rgb: ReceptacleView::default_rgb(kind),
    }
}

/// Points the camera at `target`.
fn aim(scene: &mut SceneView, target: [f32; 3]) {
    let e = scene.camera.eye;
    let d = [target[0] - e[0], target[1] - e[1], target[2] - e[2]];
    scene.camera.yaw = d[1].atan2(d[0]);
    scene.camera.pitch = d[2].atan2((d[0] * d[0] + d[1] * d[1]).sqrt());
}

fn render(r: &mut Renderer, scene: &SceneView) -> Vec<u8> {
    let mut frame = vec![0u8; r.frame_bytes()];
    r.render_into(scene, &mut frame).expect("render");
    dump(r, &frame);
    frame
}

/// With RENDER_TEST_DUMP_DIR set, every frame a test renders is also written there as PNG.
fn dump(r: &Renderer, frame: &[u8]) {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    if let Some(dir) = std::env::var_os("RENDER_TEST_DUMP_DIR") {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let name = std::thread::current()
            .name()
            .unwrap_or("test")
            .replace("::", "_");
        let path = std::path::Path::new(&dir).join(format!("{name}-{n}.png"));
        let cfg = r.config();
        render::png_out::write_rgb_png(&path, cfg.width, cfg.height, frame).expect("dump png");
    }
}

fn differing_pixels(a: &[u8], b: &[u8]) -> usize {
    a.chunks_exact(3)
        .zip(b.chunks_exact(3))
        .filter(|(x, y)| x != y)
        .count()
}

#[test]
fn red_object_in_centre_gives_red_centre_pixels() {
    let mut r = renderer("128x128");
    let mut scene = room();
    scene
        .objects
        .push(object(1, "casserole", [220, 20, 20], 1.5, [2.0, 3.0, 0.0]));
    aim(&mut scene, [2.0, 3.0, 0.07 * 1.5]);
    let frame = render(&mut r, &scene);
    let (w, h) = (128usize, 128usize);
    for y in h / 2 - 3..h / 2 + 3 {
        for x in w / 2 - 3..w / 2 + 3 {
            let p = &frame[(y * w + x) * 3..(y * w + x) * 3 + 3];
            let (red, green, blue) = (p[0] as i32, p[1] as i32, p[2] as i32);
            assert!(
                red > green + 60 && red > blue + 60,
                "pixel ({x},{y}) = {p:?}"
            );
        }
    }
    // And the same spot without the casserole is not red.
    scene.objects.clear();
    let empty = render(&mut r, &scene);
    let p = &empty[(h / 2 * w + w / 2) * 3..(h / 2 * w + w / 2) * 3 + 3];
    assert!((p[0] as i32) < p[1] as i32 + 60, "{p:?}");
}

#[test]
fn object_behind_cabinet_is_absent_from_frame() {
    let mut r = renderer("128x128");
    let mut scene = room();
    scene
        .receptacles
        .push(receptacle("cabinet", [3.0, 3.0, 0.6], [0.3, 0.6, 0.6]));
    let hidden = object(5, "casserole", [230, 30, 30], 1.4, [3.6, 3.0, 0.0]);
    aim(&mut scene, [3.6, 3.0, 0.05]);
    let without = render(&mut r, &scene);
    scene.objects.push(hidden);
    let with = render(&mut r, &scene);
    assert_eq!(
        differing_pixels(&with, &without),
        0,
        "the hidden cup changed pixels"
    );
    assert!(r.object_pixel_counts(&scene).unwrap().is_empty());

    // The test can fail: with the cabinet gone the cup is seen.
    scene.receptacles.clear();
    let counts = r.object_pixel_counts(&scene).unwrap();
    assert_eq!(counts.len(), 1);
    assert_eq!(counts[0].object_id, 5);
    assert!(counts[0].pixels > 10, "{counts:?}");
}

#[test]
fn opening_a_drawer_changes_the_frame_without_reuploading_the_scene() {
    let mut r = renderer("128x128");
    let mut scene = room();
    scene
        .receptacles
        .push(receptacle("drawer", [2.8, 3.0, 0.45], [0.25, 0.45, 0.45]));
    aim(&mut scene, [2.8, 3.0, 0.5]);
    let mut closed = vec![0u8; r.frame_bytes()];
    let first = r.render_into(&scene, &mut closed).unwrap();
    assert!(first.static_uploaded);
    scene.receptacles[0].is_open = true;
    let mut open = vec![0u8; r.frame_bytes()];
    let second = r.render_into(&scene, &mut open).unwrap();
    assert!(
        !second.static_uploaded,
        "is_open must only touch dynamic instances"
    );
    let changed = differing_pixels(&closed, &open);
    assert!(changed > 128 * 128 / 100, "only {changed} pixels changed");
}

#[test]
fn opening_cabinet_and_fridge_doors_changes_the_frame() {
    let mut r = renderer("128x128");
    for kind in ["cabinet", "fridge"] {
        let mut scene = room();
        scene
            .receptacles
            .push(receptacle(kind, [3.0, 3.0, 0.8], [0.3, 0.4, 0.8]));
        aim(&mut scene, [3.0, 3.0, 0.8]);
        let closed = render(&mut r, &scene);
        scene.receptacles[0].is_open = true;
        let open = render(&mut r, &scene);
        assert!(differing_pixels(&closed, &open) > 128 * 128 / 50, "{kind}");
    }
}

#[test]
fn large_object_covers_more_pixels_than_small_one() {
    let mut r = renderer("128x128");
    let mut scene = room();
    aim(&mut scene, [2.5, 3.0, 0.1]);
    let mut area = |scale: f32| {
        scene.objects = vec![object(9, "bowl", [40, 160, 60], scale, [2.5, 3.0, 0.0])];
        let counts = r.object_pixel_counts(&scene).unwrap();
        counts.first().map_or(0, |c| c.pixels)
    };
    let small = area(0.7);
    let large = area(1.4);
    assert!(small > 0);
    assert!(
        large as f32 > 2.5 * small as f32,
        "small {small} large {large}"
    );
}

#[test]
fn same_scene_gives_same_bytes_even_in_a_fresh_renderer() {
    let mut a = renderer("128x128");
    let first = render(&mut a, &SceneView::demo());
    let second = render(&mut a, &SceneView::demo());
    let mut b = renderer("128x128");
    let third = render(&mut b, &SceneView::demo());
    assert!(first == second && second == third);
}

#[test]
fn batch_matches_single_renders() {
    let mut r = renderer("128x128");
    let mut scenes = Vec::new();
    for i in 0..3 {
        let mut s = SceneView::demo();
        s.camera.yaw += 0.4 * i as f32;
        s.receptacles[2].is_open = i % 2 == 0;
        scenes.push(s);
    }
    let mut batch = vec![0u8; r.frame_bytes() * 3];
    let stats = r.render_batch_contiguous(&scenes, &mut batch).unwrap();
    assert_eq!(stats.len(), 3);
    let mut single = renderer("128x128");
    for (i, s) in scenes.iter().enumerate() {
        let frame = render(&mut single, s);
        assert!(
            frame == batch[i * frame.len()..(i + 1) * frame.len()],
            "env {i}"
        );
    }
    assert_ne!(
        batch[..r.frame_bytes()],
        batch[r.frame_bytes()..2 * r.frame_bytes()]
    );
}

#[test]
fn direct_gpu_and_cpu_rgb_packing_give_the_same_bytes() {
    // 37 × 53 has an odd pixel count (the last 4-pixel group is partial) and rows that the
    // CPU path pads; batches of 3 check the per-layer frame offsets. 48 × 64 rows are whole
    // 16-pixel blocks, which the pack writes with streaming stores.
    for (height, width) in [(37, 53), (48, 64), (128, 128)] {
        let scenes: Vec<SceneView> = (0..3)
            .map(|i| {
                let mut s = SceneView::demo();
                s.camera.yaw += 0.5 * i as f32;
                s
            })
            .collect();
        let frames = |rgb_pack| {
            let cfg = RenderConfig {
                rgb_pack,
                ..RenderConfig::default().with_resolution(height, width)
            };
            let mut r = Renderer::new(&cfg).unwrap();
            let mut batch = vec![0u8; r.frame_bytes() * scenes.len()];
            r.render_batch_contiguous(&scenes, &mut batch).unwrap();
            let single = render(&mut r, &scenes[1]);
            (batch, single)
        };
        let (gpu_batch, gpu_single) = frames(RgbPack::Gpu);
        let (cpu_batch, cpu_single) = frames(RgbPack::Cpu);
        assert!(gpu_batch == cpu_batch, "{height}x{width} batch");
        assert!(gpu_single == cpu_single, "{height}x{width} single");
        // Direct reads lavapipe's render targets in place; elsewhere init refuses it.
        let probe = RenderConfig {
            rgb_pack: RgbPack::Direct,
            ..RenderConfig::default().with_resolution(height, width)
        };
        if let Err(RendererInitError::DirectUnsupported { adapter, .. }) = Renderer::new(&probe) {
            assert!(!adapter.contains("(Vulkan)") || !adapter.starts_with("llvmpipe"));
        } else {
            let (direct_batch, direct_single) = frames(RgbPack::Direct);
            assert!(direct_batch == cpu_batch, "{height}x{width} direct batch");
            assert!(
                direct_single == cpu_single,
                "{height}x{width} direct single"
            );
        }
        let frame = gpu_single.len();
        assert!(gpu_single == gpu_batch[frame..2 * frame]);
        assert!(gpu_single.iter().any(|&b| b != gpu_single[0]));
    }
}

#[test]
fn flat_shading_of_boxes_gives_the_same_bytes_as_interpolating() {
    let scenes: Vec<SceneView> = (0..4)
        .map(|step| render::bench::bench_scene(step, step))
        .collect();
    let frames = |flat_faceted| {
        let cfg = RenderConfig {
            flat_faceted,
            ..RenderConfig::default().with_resolution(96, 128)
        };
        let mut r = Renderer::new(&cfg).unwrap();
        let mut batch = vec![0u8; r.frame_bytes() * scenes.len()];
        r.render_batch_contiguous(&scenes, &mut batch).unwrap();
        batch
    };
    let (flat, smooth) = (frames(true), frames(false));
    assert!(
        flat == smooth,
        "{} bytes differ",
        differing_pixels(&flat, &smooth)
    );
    assert!(flat.iter().any(|&b| b != flat[0]));
}

#[test]
fn contents_of_a_closed_cabinet_do_not_show_through_the_door_seam() {
    let mut r = Renderer::new(&RenderConfig::default().with_resolution(240, 320)).unwrap();
    let mut scene = room();
    // Looking down at the seam between the leaves from just in front, as the robot does.
    scene.camera = CameraView {
        eye: [2.4, 3.0, 1.41],
        yaw: 0.0,
        pitch: -0.52,
    };
    scene
        .receptacles
        .push(receptacle("cabinet", [3.0, 3.0, 0.45], [0.25, 0.47, 0.45]));
    scene
        .objects
        .push(object(7, "vase", [220, 30, 30], 1.0, [3.0, 3.0, 0.12]));
    let closed = r.object_pixel_counts(&scene).unwrap();
    assert!(closed.is_empty(), "{closed:?}");
    scene.receptacles[0].is_open = true;
    let open = r.object_pixel_counts(&scene).unwrap();
    assert!(open.first().is_some_and(|o| o.pixels > 20), "{open:?}");
}

#[test]
fn envs_taking_turns_in_their_own_slots_keep_static_uploads() {
    let mut r = renderer("128x128");
    let a = SceneView::demo();
    let mut b = room();
    b.receptacles
        .push(receptacle("cabinet", [3.0, 3.0, 0.5], [0.25, 0.5, 0.5]));
    let mut frame_a = vec![0u8; r.frame_bytes()];
    let mut frame_b = vec![0u8; r.frame_bytes()];
    assert!(
        r.render_into_slot(0, &a, &mut frame_a)
            .unwrap()
            .static_uploaded
    );
    assert!(
        r.render_into_slot(1, &b, &mut frame_b)
            .unwrap()
            .static_uploaded
    );
    for _ in 0..2 {
        let again_a = r.render_into_slot(0, &a, &mut frame_a).unwrap();
        let again_b = r.render_into_slot(1, &b, &mut frame_b).unwrap();
        assert!(!again_a.static_uploaded && !again_b.static_uploaded);
    }
    let mut fresh = renderer("128x128");
    assert!(frame_a == render(&mut fresh, &a));
    assert!(frame_b == render(&mut fresh, &b));
    // One slot shared by both scenes re-uploads on every switch.
    assert!(
        r.render_into_slot(0, &b, &mut frame_b)
            .unwrap()
            .static_uploaded
    );
}

#[test]
fn batches_larger_than_one_pass_are_split() {
    let cfg = RenderConfig {
        max_envs_per_pass: 2,
        ..RenderConfig::default()
    };
    let mut r = Renderer::new(&cfg).unwrap();
    assert_eq!(r.max_envs_per_pass(), 2);
    let scenes: Vec<SceneView> = (0..5)
        .map(|i| {
            let mut s = SceneView::demo();
            s.camera.yaw += 0.3 * i as f32;
            s
        })
        .collect();
    let mut batch = vec![0u8; r.frame_bytes() * 5];
    r.render_batch_contiguous(&scenes, &mut batch).unwrap();
    let last = render(&mut r, &scenes[4]);
    assert!(last == batch[4 * last.len()..]);
}

#[test]
fn set_of_marks_is_off_by_default_and_numbers_visible_objects() {
    let scene = SceneView::demo();
    let mut plain = renderer("224x224");
    let mut frame = vec![0u8; plain.frame_bytes()];
    let stats = plain.render_into(&scene, &mut frame).unwrap();
    assert!(stats.marks.is_empty());
    let cfg = RenderConfig {
        set_of_marks: true,
        ..RenderConfig::preset("224x224").unwrap()
    };
    let mut marked = Renderer::new(&cfg).unwrap();
    let mut with_marks = vec![0u8; marked.frame_bytes()];
    let stats = marked.render_into(&scene, &mut with_marks).unwrap();
    assert!(stats.marks.len() >= 3, "{:?}", stats.marks);
    let numbers: Vec<u32> = stats.marks.iter().map(|m| m.number).collect();
    assert_eq!(numbers, (1..=stats.marks.len() as u32).collect::<Vec<_>>());
    assert!(differing_pixels(&frame, &with_marks) > 0);
    let visible = plain.object_pixel_counts(&scene).unwrap();
    for mark in &stats.marks {
        assert!(visible.iter().any(|v| v.object_id == mark.object_id));
    }
}

#[test]
fn held_object_is_drawn_in_front_of_the_camera() {
    let mut r = renderer("128x128");
    let mut scene = room();
    let mut cup = object(3, "cup", [20, 20, 220], 1.0, [100.0, 100.0, 0.0]);
    cup.held = true;
    scene.objects.push(cup);
    let counts = r.object_pixel_counts(&scene).unwrap();
    assert!(counts.first().is_some_and(|c| c.pixels > 50), "{counts:?}");
}

#[test]
fn wrong_output_size_is_an_error_not_a_panic() {
    let mut r = renderer("128x128");
    let mut small = vec![0u8; 10];
    match r.render_into(&SceneView::demo(), &mut small) {
        Err(RenderError::OutputSize { expected, got, .. }) => {
            assert_eq!((expected, got), (128 * 128 * 3, 10))
        }
        other => panic!("expected OutputSize, got {other:?}"),
    }
}

#[test]
fn resolution_over_device_limit_is_refused_naming_the_limit() {
    let cfg = RenderConfig::default().with_resolution(128, 1 << 20);
    match Renderer::new(&cfg) {
        Err(e @ RendererInitError::ResolutionOverLimit { .. }) => {
            assert!(e.to_string().contains("max_texture_dimension_2d"), "{e}")
        }
        other => panic!("expected ResolutionOverLimit, got {other:?}"),
    }
}

#[test]
fn things_in_another_room_are_skipped_and_cannot_be_seen() {
    let mut r = renderer("128x128");
    let mut scene = room();
    scene.rooms.push(RoomView::with_default_colours(
        "kitchen",
        [6.0, 0.0],
        [10.0, 6.0],
    ));
    aim(&mut scene, [5.9, 3.0, 1.0]);
    let alone = render(&mut r, &scene);
    let mut other = vec![0u8; r.frame_bytes()];
    let before = r.render_into(&scene, &mut other).unwrap().instances;
    scene
        .objects
        .push(object(4, "cushion", [250, 0, 250], 2.0, [7.0, 3.0, 0.0]));
    let after = r.render_into(&scene, &mut other).unwrap().instances;
    assert_eq!(before, after, "the other room's cushion was drawn");
    assert_eq!(differing_pixels(&alone, &other), 0);
    // From outside every room the renderer draws all cells.
    scene.camera.eye = [-1.0, 3.0, 1.41];
    let outside = r.render_into(&scene, &mut other).unwrap().instances;
    assert!(outside > after);
}

#[test]
fn explicit_walls_with_a_door_gap_show_the_next_room() {
    let mut r = renderer("128x128");
    let mut scene = room();
    scene.rooms.push(RoomView::with_default_colours(
        "kitchen",
        [6.0, 0.0],
        [10.0, 6.0],
    ));
    // The shared wall at x = 6 with a 1 m door gap around y = 3, plus the outer walls.
    let wall = |centre: [f32; 3], half_extents: [f32; 3]| render::WallView {
        centre,
        half_extents,
    };
    scene.walls = vec![
        wall([6.0, 1.25, 1.3], [0.05, 1.25, 1.3]),
        wall([6.0, 4.75, 1.3], [0.05, 1.25, 1.3]),
        wall([5.0, 0.0, 1.3], [5.0, 0.05, 1.3]),
        wall([5.0, 6.0, 1.3], [5.0, 0.05, 1.3]),
        wall([0.0, 3.0, 1.3], [0.05, 3.0, 1.3]),
        wall([10.0, 3.0, 1.3], [0.05, 3.0, 1.3]),
    ];
    aim(&mut scene, [7.5, 3.0, 0.1]);
    scene
        .objects
        .push(object(4, "cushion", [250, 0, 250], 2.0, [7.5, 3.0, 0.0]));
    let seen = r.object_pixel_counts(&scene).unwrap();
    assert!(seen.first().is_some_and(|o| o.pixels > 10), "{seen:?}");
    // Move the cushion behind the wall next to the gap: hidden again.
    scene.objects[0].position = [7.0, 0.8, 0.0];
    aim(&mut scene, [7.0, 0.8, 0.1]);
    assert!(r.object_pixel_counts(&scene).unwrap().is_empty());
}

#[test]
fn distant_small_parts_take_coarse_meshes_without_changing_what_is_seen() {
    let cfg = |lod_px| RenderConfig {
        lod_px,
        ..RenderConfig::preset("128x128").expect("known preset")
    };
    let mut lod = Renderer::new(&cfg(7.5)).expect("CPU adapter");
    let mut full = Renderer::new(&cfg(0.0)).expect("CPU adapter");
    let mut scene = room();
    aim(&mut scene, [5.0, 3.0, 0.3]);
    // A toy 4 m away covers a few pixels; a bowl (one part) 0.6 m away covers many.
    scene.objects = vec![
        object(1, "toy", [220, 30, 30], 1.0, [5.0, 3.0, 0.0]),
        object(2, "bowl", [30, 30, 220], 1.5, [1.6, 3.0, 0.9]),
    ];
    let mut frame = vec![0u8; lod.frame_bytes()];
    let stats = lod.render_into(&scene, &mut frame).unwrap();
    assert!(stats.coarse_instances >= 1, "{stats:?}");
    assert!(stats.coarse_instances < stats.instances, "{stats:?}");
    let full_stats = full.render_into(&scene, &mut frame).unwrap();
    assert_eq!(full_stats.coarse_instances, 0);
    assert_eq!(full_stats.instances, stats.instances);

    // The near bowl is drawn in full detail; the far one keeps its area to within its outline.
    let areas = |r: &mut Renderer| -> Vec<(u32, u32)> {
        let mut counts = r.object_pixel_counts(&scene).unwrap();
        counts.sort_by_key(|c| c.object_id);
        counts.iter().map(|c| (c.object_id, c.pixels)).collect()
    };
    let (with_lod, without) = (areas(&mut lod), areas(&mut full));
    assert_eq!(with_lod.len(), 2, "{with_lod:?}");
    assert_eq!(
        with_lod[1], without[1],
        "the near bowl changed: {with_lod:?} {without:?}"
    );
    let (far_lod, far_full) = (with_lod[0].1 as f32, without[0].1 as f32);
    assert!(far_full > 4.0, "{without:?}");
    assert!(
        (far_lod - far_full).abs() <= 0.25 * far_full + 2.0,
        "coarse {far_lod} px against full {far_full} px"
    );
}
