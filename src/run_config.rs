//! The whole run's configuration (one TOML document, one section per role) and the
//! run directory layout that `askact train` writes.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    #[serde(default)]
    pub run: RunSection,
    #[serde(default)]
    pub train: TrainSection,
    /// Shared-memory QoS for every process of the run (copied into each role).
    #[serde(default)]
    pub transport: shm_schema::TransportConfig,
    /// The world: `askact train` copies it into the actors' and the broker's role
    /// configs (`actor.sim`, `broker.sim`) and the final evaluation uses it.
    #[serde(default)]
    pub sim: sim::SimConfig,
    #[serde(default)]
    pub actor: actors::ActorConfig,
    #[serde(default)]
    pub learner: learner::LearnerConfig,
    #[serde(default)]
    pub broker: broker::BrokerConfig,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// The run directory: config.toml, checkpoints/, tb/, episodes/, logs/.
    pub dir: String,
    /// Master seed; every role derives its own streams from it.
    pub seed: u64,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            dir: "runs/default".into(),
            seed: 0,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TrainSection {
    /// Length of the run in env steps (all envs together).
    pub total_steps: u64,
    /// Env-actor processes.
    pub actors: u32,
    /// A crashed actor is restarted at most this often.
    pub max_actor_restarts: u32,
    /// First restart delay; doubles with each restart of the same actor.
    pub restart_backoff_ms: u64,
    /// Episodes per split in the final evaluation table.
    pub eval_episodes: usize,
    /// Which CPUs each role may run on. Off by default, and left out of the saved
    /// config when off, so earlier runs keep their config hashes.
    #[serde(skip_serializing_if = "CpuAffinity::is_off")]
    pub cpu_affinity: CpuAffinity,
}

impl Default for TrainSection {
    fn default() -> Self {
        Self {
            total_steps: 20_000,
            actors: 2,
            max_actor_restarts: 5,
            restart_backoff_ms: 200,
            eval_episodes: 50,
            cpu_affinity: CpuAffinity::Off,
        }
    }
}

/// `train.cpu_affinity`: where the launcher lets its children run.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum CpuAffinity {
    /// Every role on every CPU the launcher may use (the scheduler decides).
    #[default]
    Off,
    /// The learner on CPUs of its own (as many as its torch threads, at least one),
    /// the broker and the actors on the rest, as Sample Factory pins its workers: on a
    /// small machine an actor otherwise preempts the learner in the middle of its
    /// update. Needs at least two CPUs (else it is off, with a warning). Meant for a
    /// machine that runs one training job: two such runs would share the learner CPUs.
    Split,
}

impl CpuAffinity {
    fn is_off(&self) -> bool {
        *self == CpuAffinity::Off
    }
}

/// Sections that may change on `--resume` (how long to run, where to log); any
/// other difference makes the checkpoint meaningless, so resume refuses it.
const RESUMABLE_KEYS: &[&str] = &[
    "train.total_steps",
    "train.eval_episodes",
    "train.cpu_affinity",
    "run.dir",
    "learner.checkpoint_every",
    "learner.keep_checkpoints",
    "learner.checkpoint_write_ms",
];

/// Lists `key: saved -> asked` for every leaf that differs and is not resumable.
pub fn incompatible_differences(saved: &RunConfig, asked: &RunConfig) -> Vec<String> {
    let (Ok(a), Ok(b)) = (toml::Value::try_from(saved), toml::Value::try_from(asked)) else {
        return vec!["configs cannot be compared (serialisation failed)".into()];
    };
    let mut out = Vec::new();
    diff_values("", &a, &b, &mut out);
    out.retain(|line| {
        !RESUMABLE_KEYS
            .iter()
            .any(|k| line.starts_with(&format!("{k}:")))
    });
    out
}

fn diff_values(path: &str, a: &toml::Value, b: &toml::Value, out: &mut Vec<String>) {
    match (a, b) {
        (toml::Value::Table(ta), toml::Value::Table(tb)) => {
            let mut keys: Vec<&String> = ta.keys().chain(tb.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let sub = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match (ta.get(k), tb.get(k)) {
                    (Some(x), Some(y)) => diff_values(&sub, x, y, out),
                    (x, y) => out.push(format!("{sub}: {} -> {}", show(x), show(y))),
                }
            }
        }
        _ if a != b => out.push(format!("{path}: {a} -> {b}")),
        _ => {}
    }
}

fn show(v: Option<&toml::Value>) -> String {
    v.map_or_else(|| "(unset)".into(), ToString::to_string)
}

/// The run directory's parts.
#[derive(Debug, Clone)]
pub struct RunLayout {
    pub root: PathBuf,
    pub checkpoints: PathBuf,
    pub tb: PathBuf,
    pub episodes: PathBuf,
    pub logs: PathBuf,
}

impl RunLayout {
    pub fn at(root: &Path) -> Self {
        Self {
            root: root.to_path_buf(),
            checkpoints: root.join("checkpoints"),
            tb: root.join("tb"),
            episodes: root.join("episodes"),
            logs: root.join("logs"),
        }
    }

    pub fn create(root: &Path) -> anyhow::Result<Self> {
        let layout = Self::at(root);
        for dir in [
            &layout.root,
            &layout.checkpoints,
            &layout.tb,
            &layout.episodes,
            &layout.logs,
        ] {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        Ok(layout)
    }

    pub fn config_path(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    pub fn metrics_path(&self) -> PathBuf {
        // The learner writes its JSONL beside the TensorBoard events.
        self.tb.join("metrics.jsonl")
    }

    pub fn write_config(&self, cfg: &RunConfig) -> anyhow::Result<()> {
        let text = toml::to_string_pretty(cfg).context("serialising the resolved config")?;
        let header = "# Resolved askact config (file + --set overrides + defaults).\n";
        std::fs::write(self.config_path(), format!("{header}{text}"))
            .with_context(|| format!("writing {}", self.config_path().display()))
    }
}

/// A hash of the resolved config without where the run lives (`run.dir`), so two runs
/// of one config in different directories share it; stored in every episode log.
pub fn config_hash(cfg: &RunConfig) -> String {
    let mut identity = cfg.clone();
    identity.run.dir.clear();
    let text = toml::to_string(&identity).unwrap_or_default();
    format!("fnv1a64:{:016x}", shm_schema::fnv1a64(text.as_bytes()))
}

/// A run id that is unique on this host: pid and start time.
pub fn fresh_run_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    format!("r{}-{:x}", std::process::id(), nanos % 0xffff_ffff)
}

/// The per-role config files `askact train` hands its children.
#[derive(Debug, Clone)]
pub struct RoleConfigs {
    pub actor: PathBuf,
    pub learner: PathBuf,
    pub broker: PathBuf,
}

/// Writes each role's section, with the run's identity (run id, shm prefix, run
/// directory) filled in, to `logs/roles/<role>.toml`.
pub fn write_role_configs(
    cfg: &RunConfig,
    layout: &RunLayout,
    run_id: &str,
    prefix: &str,
    resume: bool,
) -> anyhow::Result<RoleConfigs> {
    let dir = layout.logs.join("roles");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut transport = cfg.transport.clone();
    transport.run_id = run_id.to_owned();
    transport.prefix = prefix.to_owned();
    transport.max_actors = transport.max_actors.max(cfg.train.actors as usize);

    // `[sim]` is the one place the world is configured; a differing copy in a role
    // section would be silently overwritten, so it is refused instead.
    for (section, copy) in [
        ("actor.sim", &cfg.actor.sim),
        ("broker.sim", &cfg.broker.sim),
    ] {
        if *copy != sim::SimConfig::default() && *copy != cfg.sim {
            anyhow::bail!("{section} differs from [sim]; set the world under [sim] only");
        }
    }
    if let learner::run::EnvSource::Gather(source) = &cfg.learner.source {
        if source.sim != sim::SimConfig::default() && source.sim != cfg.sim {
            anyhow::bail!("learner.source.sim differs from [sim]; set the world under [sim] only");
        }
    }
    // Likewise `[transport]`: the launcher fills in each role's copy.
    let gather_transport = match &cfg.learner.source {
        learner::run::EnvSource::Gather(source) => Some(&source.gather.transport),
        _ => None,
    };
    for (section, copy) in [
        ("actor.transport", Some(&cfg.actor.transport)),
        ("broker.transport", Some(&cfg.broker.transport)),
        ("learner.source.gather.transport", gather_transport),
    ] {
        if copy.is_some_and(|c| !c.is_default() && *c != cfg.transport) {
            anyhow::bail!("{section} differs from [transport]; set it under [transport] only");
        }
    }
    let mut actor = cfg.actor.clone();
    actor.transport = transport.clone();
    actor.seed = actor.seed.wrapping_add(cfg.run.seed);
    actor.sim = cfg.sim.clone();

    let mut broker = cfg.broker.clone();
    broker.transport = transport.clone();
    broker.sim = cfg.sim.clone();
    broker.config_hash = config_hash(cfg);
    broker.mcap.dir = layout.episodes.clone();
    broker.stats_path = Some(layout.logs.join("broker_stats.json"));

    let mut learner = cfg.learner.clone();
    learner.run_dir = layout.root.clone();
    if let learner::run::EnvSource::Gather(source) = &mut learner.source {
        source.gather.transport = transport;
        source.sim = cfg.sim.clone();
        source.expect_actors = cfg.train.actors;
    }
    let envs = u64::from(cfg.train.actors.max(1)) * u64::from(actor.n_envs.max(1));
    learner.total_updates = learner
        .trainer
        .updates_for_steps(cfg.train.total_steps, 0, 0, envs as usize)
        .max(1);
    // The learner counts the rest from the checkpoint's env steps when resuming (it may
    // have run at another number of env steps per update).
    learner.total_env_steps = cfg.train.total_steps.max(1);
    if resume {
        learner.resume = Some(layout.checkpoints.clone());
        // New episodes after the checkpoint, not the first ones again; the same ones on
        // another resume from the same checkpoint (the lost updates are redone alike).
        actor.resumed_at_update = learner::retention::newest(&layout.checkpoints)
            .and_then(|p| learner::retention::update_of(&p))
            .unwrap_or(0);
    }

    let write = |name: &str, text: Result<String, toml::ser::Error>| -> anyhow::Result<PathBuf> {
        let path = dir.join(format!("{name}.toml"));
        let text = text.with_context(|| format!("serialising the {name} config"))?;
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
        Ok(path)
    };
    Ok(RoleConfigs {
        actor: write("actor", toml::to_string_pretty(&actor))?,
        learner: write("learner", toml::to_string_pretty(&learner))?,
        broker: write("broker", toml::to_string_pretty(&broker))?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn role_configs_carry_the_run_sim_section_and_a_config_hash() {
        let tmp = tempfile::tempdir().unwrap();
        let layout = RunLayout::create(tmp.path()).unwrap();
        let mut cfg = RunConfig::default();
        cfg.sim.max_steps = 33;
        cfg.learner.source = learner::run::EnvSource::Gather(Default::default());
        let roles = write_role_configs(&cfg, &layout, "r1", "p1", false).unwrap();
        let actor: actors::ActorConfig =
            toml::from_str(&std::fs::read_to_string(&roles.actor).unwrap()).unwrap();
        let broker: broker::BrokerConfig =
            toml::from_str(&std::fs::read_to_string(&roles.broker).unwrap()).unwrap();
        assert_eq!(actor.sim.max_steps, 33);
        assert_eq!(broker.sim, actor.sim);
        assert_eq!(broker.config_hash, config_hash(&cfg));
        let learner: learner::run::LearnerConfig =
            toml::from_str(&std::fs::read_to_string(&roles.learner).unwrap()).unwrap();
        match &learner.source {
            learner::run::EnvSource::Gather(g) => assert_eq!(g.sim, cfg.sim),
            other => panic!("{other:?}"),
        }
        // The run's config.toml shows the world once: the role copies are filled in later.
        layout.write_config(&cfg).unwrap();
        let written = std::fs::read_to_string(layout.config_path()).unwrap();
        let sections: Vec<&str> = written
            .lines()
            .filter(|l| l.starts_with('[') && l.contains('.'))
            .map(|l| l.trim_matches(|c| c == '[' || c == ']'))
            .filter(|l| l.ends_with(".sim") || l.ends_with(".transport"))
            .collect();
        assert!(sections.is_empty(), "{sections:?}");
        assert!(written.contains("\n[sim]\n"), "{written}");
        assert!(written.contains("max_steps = 33"), "{written}");
        // Where the run lives is not part of the hash; what it simulates is.
        let mut moved = cfg.clone();
        moved.run.dir = "elsewhere".into();
        assert_eq!(config_hash(&moved), config_hash(&cfg));
        moved.sim.max_steps = 34;
        assert_ne!(config_hash(&moved), config_hash(&cfg));
        // A differing copy under [actor.sim] would be overwritten, so it is refused.
        cfg.actor.sim.max_steps = 12;
        let err = write_role_configs(&cfg, &layout, "r1", "p1", false).unwrap_err();
        assert!(err.to_string().contains("actor.sim"), "{err}");
        cfg.actor.sim = cfg.sim.clone();
        if let learner::run::EnvSource::Gather(g) = &mut cfg.learner.source {
            g.gather.transport.max_subscribers = 5;
        }
        let err = write_role_configs(&cfg, &layout, "r1", "p1", false).unwrap_err();
        assert!(
            err.to_string().contains("learner.source.gather.transport"),
            "{err}"
        );
    }

    /// Every `askact train` config resolves, and the ladder's rungs differ where they say.
    #[test]
    fn the_ladder_configs_resolve() {
        let load = |name: &str| -> RunConfig {
            let path = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("configs")
                .join(name);
            crate::config::load(Some(&path), &[]).unwrap_or_else(|e| panic!("{name}: {e}"))
        };
        let default = load("default.toml");
        let embedded: RunConfig = crate::config::load(None, &[]).unwrap();
        assert_eq!(config_hash(&default), config_hash(&embedded));
        let l1 = load("l1.toml");
        assert_eq!(l1.run.dir, "runs/l1");
        assert_eq!(config_hash(&l1), config_hash(&default));
        assert_eq!(l1.actor.height as i64, l1.learner.trainer.policy.image_size);
        let l2 = load("l2.toml");
        assert_eq!(l2.sim.generation.max_rooms, 2);
        assert!(l2.sim.view.action_prefixes.is_empty());
        assert_eq!(l2.sim.view.state_text, l1.sim.view.state_text);
        assert_eq!(l2.learner.trainer.policy.truncate_keep, 0.5);
        // Rung 2's PPO recipe (1,024 steps per update, KL 0.1 to the cloned policy).
        assert_eq!(l2.learner.trainer.ppo.ref_kl_coef, 0.1);
        assert_eq!(l2.learner.trainer.ppo.rollout_len, 64);
        assert_eq!(l2.learner.trainer.warm_start_rollout_len, 8);
        // 500 cloning updates of 128 steps, then 240 of 1,024 (2 critic, 238 PPO).
        assert_eq!(
            l2.learner
                .trainer
                .updates_for_steps(l2.train.total_steps, 0, 0, 16),
            740
        );
        assert_eq!(l1.learner.trainer.ppo.ref_kl_coef, 0.0);
        assert_eq!(l1.learner.trainer.policy.truncate_keep, 1.0);
        let l3 = load("l3.toml");
        assert!(l3.sim.generation.task_types.is_empty());
        assert_eq!(l3.sim.generation, sim::config::GenerationConfig::default());
        // Rung 3 clones with the value loss off the trunk; rungs 1 and 2 as PPO.
        assert_eq!(
            l3.learner.trainer.warm_start_value_grad_to_trunk,
            Some(false)
        );
        assert_eq!(l1.learner.trainer.warm_start_value_grad_to_trunk, None);
        assert_eq!(l2.learner.trainer.warm_start_value_grad_to_trunk, None);
        load("paper.toml");
    }
}
