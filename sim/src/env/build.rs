//! Building an episode: the scene, where the objects rest, the goals and subgoals, K.

use super::*;

pub(super) fn object_names(spec: &EpisodeSpec) -> Vec<String> {
    spec.objects
        .iter()
        .map(|o| {
            let other_size = spec
                .objects
                .iter()
                .any(|p| p.category == o.category && p.colour == o.colour && p.size != o.size);
            if other_size {
                format!("{} {} {}", o.size.as_str(), o.colour, o.category)
            } else {
                format!("{} {}", o.colour, o.category)
            }
        })
        .collect()
}

impl Env {
    pub fn new(spec: &EpisodeSpec, cfg: &SimConfig) -> Result<Env, EnvBuildError> {
        let (scene, occluders) = cached_scene(spec.scene_seed)?;
        Env::with_scene(spec, cfg, &scene, Some(occluders))
    }

    /// Builds on an already generated scene (the generator reuses scenes and occluders).
    pub fn with_scene(
        spec: &EpisodeSpec,
        cfg: &SimConfig,
        scene: &Scene,
        occluders: Option<Arc<Occluders>>,
    ) -> Result<Env, EnvBuildError> {
        let rec_index = |field: String, name: &str| {
            scene
                .receptacles
                .iter()
                .position(|r| r.name == name)
                .ok_or_else(|| EnvBuildError::UnknownReceptacle {
                    field,
                    name: name.to_string(),
                    scene_seed: spec.scene_seed,
                    known: scene.receptacle_names().join(", "),
                })
        };
        let names = object_names(spec);
        let mut start_of = Vec::with_capacity(spec.objects.len());
        for (i, o) in spec.objects.iter().enumerate() {
            let cat = category(&o.category).ok_or_else(|| EnvBuildError::UnknownCategory {
                index: i,
                category: o.category.clone(),
            })?;
            if !cat.colours.contains(&o.colour.as_str()) {
                return Err(EnvBuildError::UnknownColour {
                    index: i,
                    category: o.category.clone(),
                    colour: o.colour.clone(),
                });
            }
            start_of.push(rec_index(
                format!("objects[{i}].receptacle"),
                &o.receptacle,
            )?);
        }
        for i in 0..names.len() {
            for j in i + 1..names.len() {
                if names[i] == names[j] && start_of[i] == start_of[j] {
                    return Err(EnvBuildError::Indistinguishable {
                        receptacle: spec.objects[i].receptacle.clone(),
                        name: names[i].clone(),
                        a: i,
                        b: j,
                    });
                }
            }
        }
        let (goal_of, slots, known_destinations) = build_goals(spec, scene, &start_of, &rec_index)?;

        // Place objects on their surfaces, then settle them once with physics.
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0x0b1e_c7ed);
        let mut drops = Vec::with_capacity(spec.objects.len());
        let mut locals: Vec<[f32; 2]> = Vec::with_capacity(spec.objects.len());
        let mut half_extents = Vec::with_capacity(spec.objects.len());
        for (i, o) in spec.objects.iter().enumerate() {
            let base = category(&o.category).map_or([0.05; 3], |c| c.half_extents_m);
            let s = o.size.scale();
            let he = [base[0] * s, base[1] * s, base[2] * s];
            half_extents.push(he);
            let r = &scene.receptacles[start_of[i]];
            // Long side along the receptacle's x: extents stay axis-aligned in its frame.
            let mut spot = None;
            for _ in 0..200 {
                let lx = r.surface_half_m[0] - he[0];
                let ly = r.surface_half_m[1] - he[1];
                if lx < 0.0 || ly < 0.0 {
                    break;
                }
                let x = r.surface_offset_m[0] + rng.random_range(-lx..=lx);
                let y = r.surface_offset_m[1] + rng.random_range(-ly..=ly);
                let free = (0..i).filter(|&j| start_of[j] == start_of[i]).all(|j| {
                    let hj = half_extents[j];
                    (locals[j][0] - x).abs() > he[0] + hj[0] + 0.01
                        || (locals[j][1] - y).abs() > he[1] + hj[1] + 0.01
                });
                if free {
                    spot = Some([x, y]);
                    break;
                }
            }
            let Some(local) = spot else {
                return Err(EnvBuildError::NoSpace {
                    receptacle: r.name.clone(),
                });
            };
            locals.push(local);
            let yaw = r.yaw_rad
                + if rng.random_bool(0.5) {
                    0.0
                } else {
                    std::f32::consts::PI
                };
            drops.push(Drop {
                receptacle: start_of[i],
                world_xy_m: r.local_to_world_xy(local),
                yaw_rad: yaw,
                half_extents_m: he,
            });
        }
        let settled = settle_cached(scene, &drops, cfg.settle_steps);
        let objects: Vec<WorldObject> = spec
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let r = &scene.receptacles[start_of[i]];
                let (pos, yaw) = settled[i];
                // Back into the receptacle frame so drawers can carry their contents.
                let (s, c) = r.yaw_rad.sin_cos();
                let (dx, dy) = (pos[0] - r.centre_m[0], pos[1] - r.centre_m[1]);
                let local = [c * dx + s * dy, -s * dx + c * dy, pos[2] - r.surface_z_m];
                WorldObject {
                    id: i as u32,
                    name: names[i].clone(),
                    category: o.category.clone(),
                    colour: o.colour.clone(),
                    rgb: colour_rgb(&o.colour).unwrap_or([128, 128, 128]),
                    size: o.size,
                    scale: o.size.scale(),
                    position_m: pos,
                    half_extents_m: half_extents[i],
                    yaw_rad: yaw,
                    held: false,
                    receptacle: start_of[i],
                    local_m: local,
                }
            })
            .collect();

        let oracle = OracleState {
            objects: spec
                .objects
                .iter()
                .enumerate()
                .map(|(i, o)| OracleObject {
                    id: i as u32,
                    name: names[i].clone(),
                    category: o.category.clone(),
                    colour: o.colour.clone(),
                    size: o.size,
                    receptacle: o.receptacle.clone(),
                })
                .collect(),
            receptacles: scene.receptacle_names(),
            slots,
            known_destinations,
        };
        let k = compute_k(&oracle)?;
        if let Some(stored) = spec.k {
            if stored != k {
                return Err(EnvBuildError::KMismatch {
                    stored,
                    computed: k,
                });
            }
        }
        let subgoals = build_subgoals(scene, &start_of, &goal_of, cfg.reward.nav_subgoals);

        // Spawn somewhere free in a random room, facing a random direction.
        let room = &scene.rooms[rng.random_range(0..scene.rooms.len())];
        let mut base = [0.0f32; 3];
        for _ in 0..100 {
            let x = rng.random_range(room.min_xy_m[0] + 0.8..room.max_xy_m[0] - 0.8);
            let y = rng.random_range(room.min_xy_m[1] + 0.8..room.max_xy_m[1] - 0.8);
            base = [
                x,
                y,
                rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
            ];
            let inside = scene.receptacles.iter().any(|r| {
                let (s, c) = r.yaw_rad.sin_cos();
                let (dx, dy) = (x - r.centre_m[0], y - r.centre_m[1]);
                let (lx, ly) = (c * dx + s * dy, -s * dx + c * dy);
                lx.abs() < r.half_extents_m[0] + 0.3 && ly.abs() < r.half_extents_m[1] + 0.3
            });
            if !inside {
                break;
            }
        }
        let occluders = occluders.unwrap_or_else(|| Arc::new(Occluders::build(scene)));
        let world = World {
            rooms: scene.rooms.clone(),
            walls: scene.walls.clone(),
            receptacles: scene.receptacles.clone(),
            objects,
            camera: camera_at(cfg, base),
            base_pose: base,
            holding: None,
        };
        let n = spec.objects.len();
        let mut env = Env {
            spec: spec.clone(),
            cfg: cfg.clone(),
            world,
            occluders,
            seen: vec![false; n],
            at: None,
            oracle,
            goal_of,
            start_of,
            k,
            budget: cfg.budget.budget(k),
            subgoals,
            steps: 0,
            questions: 0,
            q_relevant: 0,
            q_irrelevant: 0,
            judged_useful: 0,
            invalid_actions: 0,
            episode_return: 0.0,
            done: false,
            truncated: false,
            success: false,
            pending_question: None,
            history: Vec::new(),
            last_answer: None,
            last_message: String::new(),
            egomotion: [0.0; 3],
        };
        env.update_seen();
        Ok(env)
    }
}

/// Scenes and their occluders are pure functions of the seed; resets reuse them.
pub(super) fn cached_scene(scene_seed: u64) -> Result<(Arc<Scene>, Arc<Occluders>), EnvBuildError> {
    type Cache = std::sync::Mutex<std::collections::HashMap<u64, (Arc<Scene>, Arc<Occluders>)>>;
    static CACHE: std::sync::OnceLock<Cache> = std::sync::OnceLock::new();
    // Bounded: more distinct scenes than this in one process just rebuild.
    const MAX_CACHED_SCENES: usize = 256;
    let cache = CACHE.get_or_init(Default::default);
    if let Some(hit) = cache.lock().ok().and_then(|c| c.get(&scene_seed).cloned()) {
        return Ok(hit);
    }
    let scene =
        generate_scene(scene_seed).map_err(|source| EnvBuildError::Scene { scene_seed, source })?;
    let occluders = Arc::new(Occluders::build(&scene));
    let entry = (Arc::new(scene), occluders);
    if let Ok(mut c) = cache.lock() {
        if c.len() >= MAX_CACHED_SCENES {
            c.clear();
        }
        c.insert(scene_seed, entry.clone());
    }
    Ok(entry)
}

pub(super) fn camera_at(cfg: &SimConfig, base: [f32; 3]) -> Camera {
    let forward_offset = 0.3;
    Camera {
        eye_m: [
            base[0] + forward_offset * base[2].cos(),
            base[1] + forward_offset * base[2].sin(),
            cfg.camera_height_m,
        ],
        yaw_rad: base[2],
        pitch_rad: cfg.camera_pitch_deg.to_radians(),
    }
}

type GoalParts = (Vec<usize>, Vec<Slot>, Vec<(String, String)>);

pub(super) fn build_goals(
    spec: &EpisodeSpec,
    scene: &Scene,
    start_of: &[usize],
    rec_index: &dyn Fn(String, &str) -> Result<usize, EnvBuildError>,
) -> Result<GoalParts, EnvBuildError> {
    let n = spec.objects.len();
    let mut goal_of: Vec<Option<usize>> = vec![None; n];
    let mut slots = Vec::new();
    let mut known = Vec::new();
    let preference = |gi: usize, cat: &str| -> Result<(Vec<String>, usize), EnvBuildError> {
        let p = spec
            .preferences
            .iter()
            .find(|p| p.category == cat)
            .ok_or_else(|| EnvBuildError::BadGoal {
                goal: gi,
                reason: format!("no preference for {cat:?} although its destination is hidden"),
            })?;
        for (j, o) in p.options.iter().enumerate() {
            rec_index(format!("preferences[{cat}].options[{j}]"), o)?;
        }
        let choice = p
            .options
            .iter()
            .position(|o| *o == p.choice)
            .ok_or_else(|| EnvBuildError::BadGoal {
                goal: gi,
                reason: format!("preference choice {:?} is not among its options", p.choice),
            })?;
        Ok((p.options.clone(), choice))
    };
    let assign = |gi: usize, obj: usize, dest: usize, goal_of: &mut Vec<Option<usize>>| {
        if goal_of[obj].is_some_and(|d| d != dest) {
            return Err(EnvBuildError::BadGoal {
                goal: gi,
                reason: format!("object {obj} already has another goal"),
            });
        }
        goal_of[obj] = Some(dest);
        Ok(())
    };
    for (gi, goal) in spec.goals.iter().enumerate() {
        match goal {
            Goal::Fetch {
                target,
                candidates,
                destination,
            } => {
                let mut cands = candidates.clone();
                if cands.is_empty() {
                    cands.push(*target);
                }
                for &c in cands.iter().chain(std::iter::once(target)) {
                    if c >= n {
                        return Err(EnvBuildError::UnknownObject {
                            goal: gi,
                            index: c,
                            count: n,
                        });
                    }
                }
                if !cands.contains(target) {
                    return Err(EnvBuildError::BadGoal {
                        goal: gi,
                        reason: "target is not among candidates".into(),
                    });
                }
                let cat = spec.objects[*target].category.clone();
                if cands.iter().any(|&c| spec.objects[c].category != cat) {
                    return Err(EnvBuildError::BadGoal {
                        goal: gi,
                        reason: "candidates differ in category".into(),
                    });
                }
                if cands.len() > 1 {
                    cands.sort_unstable();
                    cands.dedup();
                    let truth = cands.iter().position(|c| c == target).unwrap_or(0);
                    slots.push(Slot {
                        kind: SlotKind::Target,
                        category: cat.clone(),
                        remaining: (0..cands.len()).collect(),
                        hypotheses: cands
                            .iter()
                            .map(|&c| Hypothesis::Instance(c as u32))
                            .collect(),
                        truth,
                    });
                }
                let dest = match destination {
                    Some(d) => {
                        known.push((cat.clone(), d.clone()));
                        rec_index(format!("goals[{gi}].destination"), d)?
                    }
                    None => {
                        let (options, choice) = preference(gi, &cat)?;
                        let dest = rec_index(format!("goals[{gi}]"), &options[choice])?;
                        slots.push(Slot {
                            kind: SlotKind::Placement,
                            category: cat.clone(),
                            remaining: (0..options.len()).collect(),
                            hypotheses: options.into_iter().map(Hypothesis::Receptacle).collect(),
                            truth: choice,
                        });
                        dest
                    }
                };
                assign(gi, *target, dest, &mut goal_of)?;
            }
            Goal::Clutter {
                source,
                clutter,
                destination,
            } => {
                let src = rec_index(format!("goals[{gi}].source"), source)?;
                let dest = match destination {
                    Some(d) => Some((d.clone(), rec_index(format!("goals[{gi}].destination"), d)?)),
                    None => None,
                };
                let mut cats: Vec<String> = Vec::new();
                for (i, o) in spec.objects.iter().enumerate() {
                    if start_of[i] == src && !cats.contains(&o.category) {
                        cats.push(o.category.clone());
                    }
                }
                for c in clutter {
                    if !cats.contains(c) {
                        return Err(EnvBuildError::BadGoal {
                            goal: gi,
                            reason: format!("no {c} on the {source}"),
                        });
                    }
                }
                for cat in cats {
                    let is_clutter = clutter.contains(&cat);
                    let (mut hypotheses, truth) = match &dest {
                        Some((d, _)) => (
                            vec![Hypothesis::Keep, Hypothesis::ClutterTo(d.clone())],
                            usize::from(is_clutter),
                        ),
                        None => {
                            let (options, choice) = preference(gi, &cat)?;
                            let mut h = vec![Hypothesis::Keep];
                            h.extend(options.into_iter().map(Hypothesis::ClutterTo));
                            (h, if is_clutter { choice + 1 } else { 0 })
                        }
                    };
                    hypotheses.dedup();
                    let target_rec = match &hypotheses[truth] {
                        Hypothesis::ClutterTo(r) => Some(rec_index(format!("goals[{gi}]"), r)?),
                        _ => None,
                    };
                    for (i, &start) in start_of.iter().enumerate() {
                        if start == src && spec.objects[i].category == cat {
                            if let Some(d) = target_rec {
                                assign(gi, i, d, &mut goal_of)?;
                            }
                        }
                    }
                    slots.push(Slot {
                        kind: SlotKind::Clutter,
                        category: cat,
                        remaining: (0..hypotheses.len()).collect(),
                        hypotheses,
                        truth,
                    });
                }
            }
            Goal::MoveAll { categories } => {
                for cat in categories {
                    let (options, choice) = preference(gi, cat)?;
                    let dest = rec_index(format!("goals[{gi}]"), &options[choice])?;
                    let members: Vec<usize> = (0..n)
                        .filter(|&i| spec.objects[i].category == *cat)
                        .collect();
                    if members.is_empty() {
                        return Err(EnvBuildError::BadGoal {
                            goal: gi,
                            reason: format!("there is no {cat} to move"),
                        });
                    }
                    for i in members {
                        assign(gi, i, dest, &mut goal_of)?;
                    }
                    slots.push(Slot {
                        kind: SlotKind::Placement,
                        category: cat.clone(),
                        remaining: (0..options.len()).collect(),
                        hypotheses: options.into_iter().map(Hypothesis::Receptacle).collect(),
                        truth: choice,
                    });
                }
            }
        }
    }
    let _ = scene;
    let goal_of = goal_of
        .iter()
        .enumerate()
        .map(|(i, g)| g.unwrap_or(start_of[i]))
        .collect();
    Ok((goal_of, slots, known))
}

pub(super) fn build_subgoals(
    scene: &Scene,
    start_of: &[usize],
    goal_of: &[usize],
    nav: bool,
) -> Vec<Subgoal> {
    let mut out: Vec<Subgoal> = Vec::new();
    let mut push = |kind: SubgoalKind| {
        if !out.iter().any(|s| s.kind == kind) {
            out.push(Subgoal {
                kind,
                achieved: false,
            });
        }
    };
    for i in 0..start_of.len() {
        if start_of[i] == goal_of[i] {
            continue;
        }
        if nav {
            push(SubgoalKind::NavTo(i));
        }
        if scene.receptacles[start_of[i]].articulated {
            push(SubgoalKind::Open(start_of[i]));
        }
        push(SubgoalKind::Pick(i));
        if nav {
            push(SubgoalKind::NavGoal(i));
        }
        if scene.receptacles[goal_of[i]].articulated {
            push(SubgoalKind::Open(goal_of[i]));
        }
        push(SubgoalKind::Place(i));
    }
    let _ = Storage::Top;
    out
}
