//! Collection overlapped with the update (`overlap_collection`): while the update of
//! rollout k runs on a second thread, the envs step rollout k+1 with a copy of the
//! weights as they were before that update, as Sample Factory and VER do. The acting
//! policy is therefore exactly one update stale (`policy_lag` 1), and never more: the
//! next collection starts only after the update has joined and its weights were copied
//! into the acting policy. When the collection ends first, it waits for the update (the
//! staleness bound blocks it) and the wait is counted, rather than collecting a rollout
//! that would be two updates old.

use serde::Serialize;
use std::collections::BTreeMap;

use super::collect::{Collector, Rollout};
use super::{IterationStats, TrainError, Trainer, VecEnv};
use crate::ppo::{self, UpdateStats};

/// How one overlapped iteration spent its time (`perf/overlap_*`, `charts/policy_lag`).
#[derive(Debug, Clone, Default, Serialize)]
pub struct OverlapStats {
    /// Updates between the weights that collected the trained-on rollout and the ones it
    /// updated: 1 overlapped, 0 on the iteration that had to collect first.
    pub policy_lag: u64,
    /// Wall time of the update thread and of the collection beside it.
    pub update_s: f64,
    pub collect_s: f64,
    /// The collection finished first and waited this long for the update (the bound).
    pub collect_blocked_s: f64,
    /// The update finished first and the learner idled this long for the envs.
    pub update_idle_s: f64,
    /// Collections so far that the staleness bound held back.
    pub blocked_total: u64,
}

/// A rollout collected beside the last update, for the next one, or why its collection
/// failed: the update beside it still went through and is reported first, so the error
/// waits for the next call.
pub(super) struct Pending {
    pub rollout: Result<Rollout, TrainError>,
    pub n_envs: usize,
}

impl Trainer {
    /// One update on the rollout collected during the last call, while the next rollout
    /// is collected by the weights from before this update.
    pub(super) fn iterate_overlapped(
        &mut self,
        env: &mut dyn VecEnv,
    ) -> Result<IterationStats, TrainError> {
        let begun = std::time::Instant::now();
        let cpu_begun = crate::cputime::thread_cpu_s();
        let (started, steps_then) = *self.clock.get_or_insert((begun, self.counters.global_step));
        let u = self.counters.update;
        let n = self.agent.n_envs();
        let mut lag = 1;
        let pending = match self.pending.take() {
            Some(Pending {
                rollout: Err(e), ..
            }) => return Err(e),
            Some(Pending {
                rollout: Ok(rollout),
                n_envs,
            }) if n_envs == n => rollout,
            // The first call, a resume, or a batch of another size: collect up front.
            _ => {
                lag = 0;
                self.collect_as(env, self.steer_at(u))?
            }
        };
        let (steps, next_values, trained_on) = pending;
        let objective = self.prepare_update(u)?;
        let (adv, ret) = ppo::compute_gae(
            &steps,
            n,
            &next_values,
            self.cfg.ppo.gamma,
            self.cfg.ppo.gae_lambda,
        );
        // The acting copy holds the weights from before this update.
        let acting = match self.acting.take() {
            Some((mut vs, policy)) => {
                tch::no_grad(|| vs.copy(&self.vs))
                    .map_err(|e| TrainError::WeightCopy(e.to_string()))?;
                (vs, policy)
            }
            None => self.frozen_copy()?,
        };
        let steer = self.steer_at(u + 1);
        let Trainer {
            cfg,
            policy,
            adam,
            agent,
            sample_rng,
            shuffle_rng,
            counters,
            episode_return,
            episode_len,
            reference,
            ..
        } = self;
        let (update, update_s, collected, collect_s) = std::thread::scope(|scope| {
            let cfg: &super::TrainerConfig = cfg;
            let update = scope.spawn(move || {
                crate::denormal::flush_denormals(!cfg.keep_denormals);
                let t = std::time::Instant::now();
                let out = ppo::update(
                    &*policy,
                    adam,
                    &steps,
                    &adv,
                    &ret,
                    &cfg.ppo_for(objective),
                    objective,
                    reference.as_ref().map(|(_, p)| p),
                    shuffle_rng,
                );
                (out, t.elapsed().as_secs_f64())
            });
            let t = std::time::Instant::now();
            let mut collector = Collector {
                cfg,
                // One length throughout (Trainer::new refuses a different cloning one).
                rollout_len: cfg.ppo.rollout_len,
                agent,
                sample_rng,
                episode_return,
                episode_len,
                counters,
            };
            let collected = collector.collect(&acting.1, env, steer);
            let collect_s = t.elapsed().as_secs_f64();
            let (update, update_s) = update
                .join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
            (update, update_s, collected, collect_s)
        });
        self.acting = Some(acting);
        let blocked = collect_s < update_s;
        self.overlap_blocked += u64::from(blocked);
        let overlap = OverlapStats {
            policy_lag: lag,
            update_s,
            collect_s,
            collect_blocked_s: (update_s - collect_s).max(0.0),
            update_idle_s: (collect_s - update_s).max(0.0),
            blocked_total: self.overlap_blocked,
        };
        // The count follows the weights: an update that went through counts (and is
        // reported now, so its metrics line is written) even if the collection beside it
        // failed; that error is returned by the next call.
        if update.is_ok() {
            self.counters.update += 1;
        }
        // Keep the new rollout whatever the update did: its steps were taken.
        self.pending = Some(Pending {
            rollout: collected,
            n_envs: n,
        });
        let update: UpdateStats = update?;
        Ok(IterationStats {
            rollout: trained_on,
            update,
            counters: self.counters,
            sps: self.counters.global_step.saturating_sub(steps_then) as f64
                / started.elapsed().as_secs_f64().max(1e-9),
            iteration_s: begun.elapsed().as_secs_f64(),
            iteration_cpu_s: crate::cputime::thread_cpu_s() - cpu_begun,
            phase: super::phase_name(objective),
            overlap: Some(overlap),
            env: BTreeMap::new(),
        })
    }
}

#[cfg(test)]
mod tests {
    use tch::Device;

    use super::super::tests::{ppo_learns_the_nav_toy_task_with, tokenizer, toy_config, FailsOnce};
    use super::super::{EnvError, TrainError, Trainer, TrainerConfig};
    use crate::toy::NavToy;

    fn overlapped() -> TrainerConfig {
        let mut cfg = toy_config(0);
        cfg.overlap_collection = true;
        cfg
    }

    /// Every weight of a var store, flattened, in name order.
    fn weights(vs: &tch::nn::VarStore) -> Vec<f32> {
        let mut vars = vs.variables().into_iter().collect::<Vec<_>>();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        vars.iter()
            .flat_map(|(_, t)| Vec::<f32>::try_from(t.flatten(0, -1)).unwrap())
            .collect()
    }

    #[test]
    fn ppo_with_overlapped_collection_learns_the_nav_toy_task() {
        ppo_learns_the_nav_toy_task_with(overlapped());
    }

    /// The rollout collected beside update k comes from the weights before update k:
    /// one update stale, never two; a new batch size drops the pending rollout.
    #[test]
    fn the_acting_weights_are_exactly_one_update_stale() {
        tch::set_num_threads(1);
        let n_envs = 4;
        let cfg = overlapped();
        let per_rollout = (cfg.ppo.rollout_len * n_envs) as u64;
        let mut trainer = Trainer::new(cfg, tokenizer(), n_envs, Device::Cpu).unwrap();
        let mut env = NavToy::new(n_envs, 5);
        let w0 = weights(&trainer.vs);
        let first = trainer.iterate(&mut env).unwrap();
        assert_eq!(first.overlap.as_ref().map(|o| o.policy_lag), Some(0));
        let acting = |t: &Trainer| weights(&t.acting.as_ref().unwrap().0);
        let w1 = weights(&trainer.vs);
        assert_ne!(w0, w1, "the update moved the weights");
        assert_eq!(
            acting(&trainer),
            w0,
            "collected beside update 0 by its inputs"
        );
        let second = trainer.iterate(&mut env).unwrap();
        assert_eq!(second.overlap.as_ref().map(|o| o.policy_lag), Some(1));
        assert_eq!(acting(&trainer), w1);
        assert_ne!(weights(&trainer.vs), w1);
        // Two updates; three rollouts taken, the last waiting for update 2.
        assert_eq!(trainer.counters.update, 2);
        assert_eq!(trainer.counters.global_step, 3 * per_rollout);
        assert!(trainer.pending.is_some());
        trainer.resize_envs(n_envs);
        assert!(trainer.pending.is_none());
        let third = trainer.iterate(&mut env).unwrap();
        assert_eq!(third.overlap.as_ref().map(|o| o.policy_lag), Some(0));
        let o = third.overlap.unwrap();
        assert!(o.update_s > 0.0 && o.collect_s > 0.0, "{o:?}");
        assert!(
            o.collect_blocked_s == 0.0 || o.update_idle_s == 0.0,
            "{o:?}"
        );
    }

    /// A stop that hits the collection beside an update: the update is reported (its
    /// metrics line is written) and the stop comes back from the next call, or from
    /// `take_pending_error` when the run ends first; once either way.
    #[test]
    fn an_interrupted_collection_still_reports_the_update_beside_it() {
        tch::set_num_threads(1);
        let n_envs = 4;
        let interrupted = || {
            let cfg = overlapped();
            let rollout_len = cfg.ppo.rollout_len;
            let mut trainer = Trainer::new(cfg, tokenizer(), n_envs, Device::Cpu).unwrap();
            // The first rollout, then half of the one collected beside update 0.
            let mut env = FailsOnce {
                inner: NavToy::new(n_envs, 5),
                fail_after: rollout_len + rollout_len / 2,
                steps: 0,
                error: Some(EnvError::Interrupted),
            };
            let first = trainer.iterate(&mut env).unwrap();
            assert_eq!(first.counters.update, 1, "update 0 went through");
            assert_eq!(trainer.counters.update, 1);
            // A batch change before the next call keeps the stop.
            trainer.resize_envs(n_envs);
            (trainer, env)
        };
        let (mut trainer, mut env) = interrupted();
        let next = trainer.iterate(&mut env);
        assert!(
            matches!(next, Err(TrainError::Env(EnvError::Interrupted))),
            "{:?}",
            next.map(|s| s.counters)
        );
        assert_eq!(trainer.counters.update, 1, "no update on the lost rollout");
        assert!(trainer.take_pending_error().is_none(), "returned once");

        let (mut trainer, _) = interrupted();
        let kept = trainer.take_pending_error();
        assert!(
            matches!(kept, Some(TrainError::Env(EnvError::Interrupted))),
            "{kept:?}"
        );
        assert!(trainer.take_pending_error().is_none(), "returned once");
    }
}
