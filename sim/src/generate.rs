//! The task generator: all seven task types, single and multi object, three splits.
//! Every episode is built once to check that its relevant objects can be seen and
//! that K is computable, and carries its K.

use std::collections::HashMap;
use std::sync::Arc;

use rand::seq::{IndexedRandom, SliceRandom};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::catalog::{Group, Size, CATEGORIES};
use crate::config::{GenerationConfig, SimConfig};
use crate::env::Env;
use crate::episode::{EpisodeSpec, Goal, ObjectSpec, PreferenceSpec, Split, TaskType};
use crate::oracle::preposition;
use crate::physics::Occluders;
use crate::scene::{generate_scene, Scene, SceneError, Storage};

/// Errors generating a dataset.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    #[error("scene {scene_seed} cannot be built: {source}")]
    Scene { scene_seed: u64, source: SceneError },
    #[error("episode {index}: no valid {task_type:?} episode after {tries} tries")]
    Exhausted {
        index: usize,
        task_type: TaskType,
        tries: usize,
    },
    #[error("split {split:?} has no scenes (train_scenes/eval_scenes is 0)")]
    NoScenes { split: Split },
}

pub use crate::config::MAX_K;

/// Scene seeds of a split: training scenes for `train`, evaluation scenes otherwise.
pub fn scene_seeds(split: Split, cfg: &SimConfig) -> Vec<u64> {
    let base = cfg.scene_seed_base;
    match split {
        Split::Train => (0..cfg.train_scenes as u64).map(|i| base + i).collect(),
        _ => (0..cfg.eval_scenes as u64)
            .map(|i| base + cfg.train_scenes as u64 + i)
            .collect(),
    }
}

/// Whether a receptacle in room `room` may hold task objects under `gen.max_rooms`.
pub fn task_receptacle(room: usize, gen: &GenerationConfig) -> bool {
    gen.max_rooms == 0 || room < gen.max_rooms as usize
}

/// The scene as drafting sees it: only the receptacles `task_receptacle` allows.
fn drafting_scene(scene: &Scene, gen: &GenerationConfig) -> Scene {
    let mut s = scene.clone();
    s.receptacles.retain(|r| task_receptacle(r.room, gen));
    s
}

struct Draft {
    task_type: TaskType,
    instruction: String,
    objects: Vec<ObjectSpec>,
    goals: Vec<Goal>,
    preferences: Vec<PreferenceSpec>,
}

fn obj(category: &str, colour: &str, size: Size, receptacle: &str) -> ObjectSpec {
    ObjectSpec {
        category: category.into(),
        colour: colour.into(),
        size,
        receptacle: receptacle.into(),
    }
}

fn surface_receptacles(scene: &Scene) -> Vec<&str> {
    scene
        .receptacles
        .iter()
        .filter(|r| r.storage == Storage::Top)
        .map(|r| r.name.as_str())
        .collect()
}

fn large_surfaces(scene: &Scene) -> Vec<&str> {
    scene
        .receptacles
        .iter()
        .filter(|r| r.storage == Storage::Top && r.surface_half_m[0] * r.surface_half_m[1] > 0.15)
        .map(|r| r.name.as_str())
        .collect()
}

fn any_receptacle<'a>(scene: &'a Scene, rng: &mut ChaCha8Rng, surfaces_only: bool) -> &'a str {
    // Mostly open surfaces, sometimes inside something that must be opened.
    if rng.random_bool(0.25) && !surfaces_only {
        let inside: Vec<&str> = scene
            .receptacles
            .iter()
            .filter(|r| r.storage != Storage::Top)
            .map(|r| r.name.as_str())
            .collect();
        if let Some(r) = inside.choose(rng) {
            return r;
        }
    }
    surface_receptacles(scene)
        .choose(rng)
        .copied()
        .unwrap_or("sofa")
}

fn pick_categories(
    rng: &mut ChaCha8Rng,
    n: usize,
    exclude: &[&str],
    min_colours: usize,
) -> Vec<&'static str> {
    let mut cats: Vec<&'static str> = CATEGORIES
        .iter()
        .filter(|c| c.colours.len() >= min_colours && !exclude.contains(&c.name))
        .map(|c| c.name)
        .collect();
    cats.shuffle(rng);
    cats.truncate(n);
    cats
}

fn colours_of(cat: &str) -> &'static [&'static str] {
    crate::catalog::category(cat).map_or(&[], |c| c.colours)
}

fn destination<'a>(
    scene: &'a Scene,
    rng: &mut ChaCha8Rng,
    avoid: &[&str],
    surfaces_only: bool,
) -> &'a str {
    // Bounded: a one-room drafting scene may have no other surface.
    let mut r = any_receptacle(scene, rng, surfaces_only);
    for _ in 0..1000 {
        if !avoid.contains(&r) {
            break;
        }
        r = any_receptacle(scene, rng, surfaces_only);
    }
    r
}

fn random_size(rng: &mut ChaCha8Rng) -> Size {
    if rng.random_bool(0.5) {
        Size::Small
    } else {
        Size::Large
    }
}

/// One ambiguous (or not) fetch target of `kind`; returns the goal (indices into `objects`).
fn fetch_target(
    scene: &Scene,
    rng: &mut ChaCha8Rng,
    kind: TaskType,
    hard: bool,
    cat: &'static str,
    objects: &mut Vec<ObjectSpec>,
    gen: &GenerationConfig,
) -> (Vec<usize>, String) {
    let colours = colours_of(cat);
    let mut cols = colours.to_vec();
    cols.shuffle(rng);
    let size = random_size(rng);
    let mut spots: Vec<&str> = surface_receptacles(scene);
    spots.shuffle(rng);
    let home = any_receptacle(scene, rng, gen.open_surfaces_only);
    // A room with fewer than two surfaces cannot tell objects apart by place: they
    // share one, the K check below refuses the episode and another scene is drawn.
    let spot = |i: usize| spots.get(i % spots.len().max(1)).copied().unwrap_or(home);
    let first = objects.len();
    // (objects, description words in the instruction)
    let described = match kind {
        TaskType::NoAmbiguity => {
            objects.push(obj(cat, cols[0], size, home));
            format!("{} {cat}", cols[0])
        }
        TaskType::Attribute => {
            let n = if hard { cols.len().min(3) } else { 2 };
            for c in cols.iter().take(n) {
                objects.push(obj(cat, c, size, home));
            }
            cat.to_string()
        }
        TaskType::Spatial => {
            let n = if hard { rng.random_range(3..=4) } else { 2 };
            for r in spots.iter().take(n) {
                objects.push(obj(cat, cols[0], size, r));
            }
            format!("{} {cat}", cols[0])
        }
        TaskType::Size => {
            if hard {
                let n = rng.random_range(3..=4);
                let combos = [
                    (Size::Small, 0),
                    (Size::Large, 0),
                    (Size::Small, 1),
                    (Size::Large, 1),
                ];
                for (s, r) in combos.iter().take(n) {
                    objects.push(obj(cat, cols[0], *s, spot(*r)));
                }
            } else {
                objects.push(obj(cat, cols[0], Size::Small, home));
                objects.push(obj(cat, cols[0], Size::Large, home));
            }
            format!("{} {cat}", cols[0])
        }
        _ => {
            // Compositional: two (train) or three (unseen tasks) attributes vary.
            let mut axes = [0usize, 1, 2];
            axes.shuffle(rng);
            let varying: Vec<usize> = if hard {
                vec![0, 1, 2]
            } else {
                axes[..2].to_vec()
            };
            let mut combos = Vec::new();
            for c in 0..2 {
                for s in 0..2 {
                    for l in 0..2 {
                        let v = [c, s, l];
                        if (0..3).all(|a| varying.contains(&a) || v[a] == 0) {
                            combos.push(v);
                        }
                    }
                }
            }
            combos.shuffle(rng);
            let n = if hard {
                rng.random_range(4..=6)
            } else {
                rng.random_range(3..=4)
            };
            for v in combos.iter().take(n) {
                let size = if v[1] == 0 { Size::Small } else { Size::Large };
                objects.push(obj(cat, cols[v[0]], size, spot(v[2])));
            }
            if varying.contains(&0) {
                cat.to_string()
            } else {
                format!("{} {cat}", cols[0])
            }
        }
    };
    let cands: Vec<usize> = (first..objects.len()).collect();
    (cands, described)
}

fn fetch_draft(
    scene: &Scene,
    rng: &mut ChaCha8Rng,
    kind: TaskType,
    hard: bool,
    gen: &GenerationConfig,
) -> Draft {
    let multi = rng.random_bool(if hard { 0.5 } else { 0.3 }) && gen.max_targets >= 2;
    let n_targets = if multi { 2 } else { 1 };
    let min_colours = if kind == TaskType::Attribute || kind == TaskType::Compositional {
        3
    } else {
        2
    };
    let cats = pick_categories(rng, n_targets, &[], min_colours);
    let mut objects = Vec::new();
    let mut goals = Vec::new();
    let mut preferences = Vec::new();
    let mut parts = Vec::new();
    for cat in &cats {
        let (cands, described) = fetch_target(scene, rng, kind, hard, cat, &mut objects, gen);
        let target = *cands.choose(rng).unwrap_or(&cands[0]);
        let homes: Vec<&str> = cands
            .iter()
            .map(|&c| objects[c].receptacle.as_str())
            .collect();
        // Novel composition in unseen tasks: the destination is a hidden preference.
        let hidden = hard && kind == TaskType::Compositional && rng.random_bool(0.5);
        let dest = destination(scene, rng, &homes, gen.open_surfaces_only).to_string();
        if hidden {
            let mut options: Vec<String> = surface_receptacles(scene)
                .into_iter()
                .filter(|r| !homes.contains(r))
                .map(String::from)
                .collect();
            options.shuffle(rng);
            options.truncate(3);
            // No option: `names_task_receptacles` refuses the draft.
            let choice = options.first().cloned().unwrap_or_default();
            preferences.push(PreferenceSpec {
                category: cat.to_string(),
                options,
                choice,
            });
            parts.push(format!("put the {described} away where it belongs"));
            goals.push(Goal::Fetch {
                target,
                candidates: cands,
                destination: None,
            });
        } else {
            parts.push(format!("bring the {described} to the {dest}"));
            goals.push(Goal::Fetch {
                target,
                candidates: cands,
                destination: Some(dest),
            });
        }
    }
    let mut instruction = parts.join(" and ");
    if let Some(first) = instruction.get(..1) {
        instruction = format!("{}{}.", first.to_uppercase(), &instruction[1..]);
    }
    add_distractors(scene, rng, &mut objects, &cats, None, gen);
    Draft {
        task_type: kind,
        instruction,
        objects,
        goals,
        preferences,
    }
}

fn add_distractors(
    scene: &Scene,
    rng: &mut ChaCha8Rng,
    objects: &mut Vec<ObjectSpec>,
    exclude: &[&str],
    avoid_receptacle: Option<&str>,
    gen: &GenerationConfig,
) {
    let n = rng.random_range(4..=9).min(gen.max_distractors as usize);
    let cats = pick_categories(rng, n, exclude, 1);
    let only = gen.open_surfaces_only;
    for cat in cats {
        let colour = *colours_of(cat).choose(rng).unwrap_or(&"white");
        let mut r = any_receptacle(scene, rng, only);
        while Some(r) == avoid_receptacle {
            r = any_receptacle(scene, rng, only);
        }
        objects.push(obj(cat, colour, random_size(rng), r));
    }
}

fn clutter_draft(scene: &Scene, rng: &mut ChaCha8Rng, hard: bool, gen: &GenerationConfig) -> Draft {
    let source = *large_surfaces(scene)
        .choose(rng)
        .unwrap_or(&"kitchen counter");
    let n_cats = if hard {
        rng.random_range(4..=6)
    } else {
        rng.random_range(2..=3)
    };
    let cats = pick_categories(rng, n_cats, &[], 2);
    let mut objects = Vec::new();
    for cat in &cats {
        let cols = colours_of(cat);
        objects.push(obj(cat, cols[0], random_size(rng), source));
        if rng.random_bool(0.25) {
            objects.push(obj(cat, cols[1], random_size(rng), source));
        }
    }
    let mut clutter: Vec<String> = cats
        .iter()
        .filter(|_| rng.random_bool(0.6))
        .map(|c| c.to_string())
        .collect();
    if clutter.is_empty() {
        clutter.push(cats[0].to_string());
    }
    let given = rng.random_bool(0.4);
    let mut preferences = Vec::new();
    let destination = if given {
        Some(destination(scene, rng, &[source], gen.open_surfaces_only).to_string())
    } else {
        for cat in &cats {
            let mut options: Vec<String> = scene
                .receptacles
                .iter()
                .map(|r| r.name.clone())
                .filter(|r| r != source)
                .collect();
            options.shuffle(rng);
            options.truncate(3);
            let choice = options.first().cloned().unwrap_or_default();
            preferences.push(PreferenceSpec {
                category: cat.to_string(),
                options,
                choice,
            });
        }
        None
    };
    let instruction = match &destination {
        Some(d) => format!(
            "Clear the clutter off the {source} and put it {} the {d}.",
            preposition(d)
        ),
        None => format!("Clear the clutter off the {source}."),
    };
    add_distractors(scene, rng, &mut objects, &cats, Some(source), gen);
    Draft {
        task_type: TaskType::CleanClutter,
        instruction,
        objects,
        goals: vec![Goal::Clutter {
            source: source.to_string(),
            clutter,
            destination,
        }],
        preferences,
    }
}

fn preference_draft(
    scene: &Scene,
    rng: &mut ChaCha8Rng,
    hard: bool,
    gen: &GenerationConfig,
) -> Draft {
    let group = *Group::ALL.choose(rng).unwrap_or(&Group::Kitchenware);
    let group_cats: Vec<&'static str> = CATEGORIES
        .iter()
        .filter(|c| c.group == group)
        .map(|c| c.name)
        .collect();
    let room_name = match group {
        Group::Kitchenware => "kitchen",
        Group::Clothing if scene.rooms.iter().any(|r| r.name == "bedroom") => "bedroom",
        _ => "living room",
    };
    let room = scene
        .rooms
        .iter()
        .position(|r| r.name == room_name)
        .unwrap_or(0);
    let options: Vec<String> = scene
        .receptacles
        .iter()
        .filter(|r| r.room == room)
        .map(|r| r.name.clone())
        .collect();
    let outside: Vec<&str> = scene
        .receptacles
        .iter()
        .filter(|r| r.room != room && r.storage == Storage::Top)
        .map(|r| r.name.as_str())
        .collect();
    let want = if hard {
        rng.random_range(3..=5)
    } else {
        rng.random_range(2..=3)
    };
    let mut cats = group_cats.clone();
    cats.shuffle(rng);
    cats.truncate(want);
    let mut objects = Vec::new();
    let mut preferences = Vec::new();
    for cat in &cats {
        let cols = colours_of(cat);
        let count = if rng.random_bool(0.3) { 2 } else { 1 };
        for c in cols.iter().take(count) {
            let r = outside.choose(rng).copied().unwrap_or("sofa");
            objects.push(obj(cat, c, random_size(rng), r));
        }
        let choice = options.choose(rng).cloned().unwrap_or_default();
        preferences.push(PreferenceSpec {
            category: cat.to_string(),
            options: options.clone(),
            choice,
        });
    }
    let listed = if rng.random_bool(0.5) {
        format!("all the {}", group.phrase())
    } else {
        let plurals: Vec<&str> = cats
            .iter()
            .filter_map(|c| crate::catalog::category(c))
            .map(|c| c.plural)
            .collect();
        format!("all the {}", plurals.join(" and "))
    };
    let instruction = format!("Move {listed} to the {room_name}.");
    add_distractors(scene, rng, &mut objects, &group_cats, None, gen);
    // A group name covers the group's categories present in the scene: exactly `cats`.
    Draft {
        task_type: TaskType::Preference,
        instruction,
        objects,
        goals: vec![Goal::MoveAll {
            categories: cats.iter().map(|c| c.to_string()).collect(),
        }],
        preferences,
    }
}

fn draft(
    scene: &Scene,
    rng: &mut ChaCha8Rng,
    kind: TaskType,
    hard: bool,
    gen: &GenerationConfig,
) -> Draft {
    match kind {
        TaskType::CleanClutter => clutter_draft(scene, rng, hard, gen),
        TaskType::Preference => preference_draft(scene, rng, hard, gen),
        _ => fetch_draft(scene, rng, kind, hard, gen),
    }
}

/// Whether every receptacle `d` names is one of `scene`'s. The drafts fall back to a
/// fixed name ("sofa", "kitchen counter") or an empty choice where a drafting scene limited
/// by `max_rooms` lacks what they need; such a task would send the expert out of the task
/// rooms, to actions the view never shows.
fn names_task_receptacles(d: &Draft, scene: &Scene) -> bool {
    let known = |name: &str| scene.receptacles.iter().any(|r| r.name == name);
    let goal_names = d.goals.iter().flat_map(|g| match g {
        Goal::Fetch { destination, .. } => vec![destination.as_deref()],
        Goal::Clutter {
            source,
            destination,
            ..
        } => vec![Some(source.as_str()), destination.as_deref()],
        Goal::MoveAll { .. } => Vec::new(),
    });
    d.objects.iter().all(|o| known(&o.receptacle))
        && goal_names.flatten().all(known)
        && d.preferences.iter().all(|p| {
            !p.options.is_empty() && known(&p.choice) && p.options.iter().all(|o| known(o))
        })
}

/// Checks an env: every relevant object can be seen from its receptacle (opened).
fn relevant_visible(mut probe: Env) -> bool {
    for i in probe.relevant_objects() {
        if probe.seen(i) {
            continue;
        }
        let ri = probe.world().objects[i].receptacle;
        let name = probe.world().receptacles[ri].name.clone();
        probe.step_with_oracle(&format!("nav({name})"));
        if probe.world().receptacles[ri].articulated && !probe.world().receptacles[ri].is_open {
            probe.step_with_oracle(&format!("open({name})"));
        }
        if !probe.seen(i) {
            return false;
        }
    }
    true
}

/// Generates `n` episodes of a split; task types cycle so every type is covered.
pub fn generate_episodes(
    split: Split,
    n: usize,
    seed: u64,
    cfg: &SimConfig,
) -> Result<Vec<EpisodeSpec>, GenerateError> {
    let seeds = scene_seeds(split, cfg);
    if seeds.is_empty() {
        return Err(GenerateError::NoScenes { split });
    }
    let mut scenes: HashMap<u64, (Scene, Arc<Occluders>)> = HashMap::new();
    let hard = split == Split::UnseenTasks;
    let mut probe_cfg = cfg.clone();
    probe_cfg.max_steps = u32::MAX;
    let gen = &cfg.generation;
    let types: &[TaskType] = if gen.task_types.is_empty() {
        &TaskType::ALL
    } else {
        &gen.task_types
    };
    let max_k = gen.max_k.min(MAX_K);
    let mut out = Vec::with_capacity(n);
    for index in 0..n {
        let task_type = types[index % types.len()];
        let mut rng =
            ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ index as u64);
        let tries = 60;
        let mut made = None;
        for _ in 0..tries {
            let scene_seed = *seeds.choose(&mut rng).unwrap_or(&seeds[0]);
            if let std::collections::hash_map::Entry::Vacant(slot) = scenes.entry(scene_seed) {
                let scene = generate_scene(scene_seed)
                    .map_err(|source| GenerateError::Scene { scene_seed, source })?;
                let occ = Arc::new(Occluders::build(&scene));
                slot.insert((scene, occ));
            }
            let (scene, occ) = &scenes[&scene_seed];
            let limited = (gen.max_rooms != 0).then(|| drafting_scene(scene, gen));
            let drafting = limited.as_ref().unwrap_or(scene);
            let d = draft(drafting, &mut rng, task_type, hard, gen);
            if !names_task_receptacles(&d, drafting) {
                continue;
            }
            // A fetch whose destination is a candidate's home is no task (only a
            // drafting scene limited by `max_rooms` can run out of other surfaces).
            let trivial = d.goals.iter().any(|g| match g {
                Goal::Fetch {
                    candidates,
                    destination: Some(dest),
                    ..
                } => candidates.iter().any(|&c| d.objects[c].receptacle == *dest),
                _ => false,
            });
            if trivial {
                continue;
            }
            let spec = EpisodeSpec {
                episode_id: format!("{}-{seed}-{index:06}", split.as_str()),
                // Below 2^53 so the seed survives JSON readers that use doubles.
                seed: rng.random_range(0..1u64 << 53),
                scene_seed,
                split,
                task_type: d.task_type,
                instruction: d.instruction,
                objects: d.objects,
                goals: d.goals,
                preferences: d.preferences,
                k: None,
            };
            let Ok(env) = Env::with_scene(&spec, &probe_cfg, scene, Some(occ.clone())) else {
                continue;
            };
            let k = env.k();
            let k_ok = if task_type == TaskType::NoAmbiguity {
                k == 0
            } else {
                (1..=max_k).contains(&k)
            };
            // The user's real intent is a worst case: the optimal strategy needs all K
            // questions for it, so K is also what this episode takes.
            let asked = crate::solver::optimal_sequence(env.oracle_state()).len() as u32;
            if !k_ok || asked != k || !relevant_visible(env) {
                continue;
            }
            made = Some(EpisodeSpec { k: Some(k), ..spec });
            break;
        }
        match made {
            Some(spec) => out.push(spec),
            None => {
                return Err(GenerateError::Exhausted {
                    index,
                    task_type,
                    tries,
                })
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generation_limits_restrict_types_k_targets_and_storage() {
        let gen = GenerationConfig {
            task_types: vec![TaskType::NoAmbiguity, TaskType::Attribute],
            max_k: 1,
            max_targets: 1,
            open_surfaces_only: true,
            max_distractors: 2,
            max_rooms: 2,
        };
        let cfg = SimConfig {
            generation: gen,
            ..SimConfig::default()
        };
        let eps = generate_episodes(Split::UnseenScenes, 12, 3, &cfg).unwrap();
        for (i, e) in eps.iter().enumerate() {
            let want = [TaskType::NoAmbiguity, TaskType::Attribute][i % 2];
            assert_eq!(e.task_type, want);
            assert!(e.k.unwrap() <= 1, "{e:?}");
            assert_eq!(e.goals.len(), 1);
            let scene = generate_scene(e.scene_seed).unwrap();
            for o in &e.objects {
                let r = scene.receptacle(&o.receptacle).unwrap();
                assert_eq!(r.storage, Storage::Top, "{}", o.receptacle);
                assert!(r.room < 2, "{}", o.receptacle);
            }
            // One or two candidates plus at most two distractors.
            assert!(e.objects.len() <= 2 + 2, "{}", e.objects.len());
        }
        // The defaults still cycle through every task type.
        let a = generate_episodes(Split::Train, 14, 5, &SimConfig::default()).unwrap();
        assert!(a.iter().any(|e| e.task_type == TaskType::Preference));
    }
}
