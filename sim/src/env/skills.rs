//! Stepping: skill preconditions and effects, the question protocol, reward terms and
//! subgoals.

use super::build::camera_at;
use super::*;

impl Env {
    pub(super) fn invalid(&mut self, why: &str) -> StepOutcome {
        self.invalid_actions += 1;
        self.finish_step(
            false,
            format!("invalid: {why}"),
            RewardTerms::default(),
            None,
        )
    }

    pub(super) fn finish_step(
        &mut self,
        valid: bool,
        message: String,
        mut terms: RewardTerms,
        answer: Option<String>,
    ) -> StepOutcome {
        self.steps += 1;
        terms.step = -self.cfg.reward.step_penalty;
        if !valid {
            terms.step -= self.cfg.reward.invalid_penalty;
        }
        if !self.done && self.steps >= self.cfg.max_steps {
            self.done = true;
            self.truncated = true;
        }
        let reward = terms.total();
        self.episode_return += reward;
        if !valid {
            self.egomotion = [0.0; 3];
        }
        self.last_message = message.clone();
        StepOutcome {
            reward,
            terms,
            done: self.done,
            truncated: self.truncated,
            success: self.success,
            answer,
            valid,
            message,
            egomotion: self.egomotion,
        }
    }

    /// Nav subgoals reached by arriving at receptacle `ri`: the start of a
    /// target not yet picked, or the goal of the target in hand.
    pub(super) fn nav_subgoals(&mut self, ri: usize) -> f32 {
        let mut gained = 0.0;
        for oi in 0..self.world.objects.len() {
            if self.goal_of[oi] == self.start_of[oi] {
                continue;
            }
            let o = &self.world.objects[oi];
            if self.world.holding == Some(oi as u32) {
                if self.goal_of[oi] == ri {
                    gained += self.achieve(SubgoalKind::NavGoal(oi));
                }
            } else if !o.held && o.receptacle == ri && self.start_of[oi] == ri {
                let picked = self
                    .subgoals
                    .iter()
                    .any(|s| s.achieved && s.kind == SubgoalKind::Pick(oi));
                if !picked {
                    gained += self.achieve(SubgoalKind::NavTo(oi));
                }
            }
        }
        gained
    }

    pub(super) fn achieve(&mut self, kind: SubgoalKind) -> f32 {
        let mut gained = 0.0;
        for s in self
            .subgoals
            .iter_mut()
            .filter(|s| !s.achieved && s.kind == kind)
        {
            s.achieved = true;
            gained += self.cfg.reward.subgoal;
        }
        gained
    }

    pub(super) fn goal_satisfied(&self) -> bool {
        self.world.holding.is_none()
            && self
                .world
                .objects
                .iter()
                .enumerate()
                .all(|(i, o)| o.receptacle == self.goal_of[i])
    }

    /// Parses and applies one action; questions need a judge (see `complete_ask`).
    pub fn step(&mut self, action: &str) -> StepResult {
        if self.done {
            return StepResult::Done(StepOutcome {
                reward: 0.0,
                terms: RewardTerms::default(),
                done: true,
                truncated: self.truncated,
                success: self.success,
                answer: None,
                valid: false,
                message: "the episode is over".to_string(),
                egomotion: [0.0; 3],
            });
        }
        if self.pending_question.is_some() {
            return StepResult::Done(self.invalid("a question is waiting for its answer"));
        }
        let Some(parsed) = parse_action(action) else {
            return StepResult::Done(self.invalid("not a skill call"));
        };
        if let Action::Ask(question) = parsed {
            self.pending_question = Some(question.clone());
            return StepResult::NeedsJudge(Box::new(self.judge_context(&question)));
        }
        StepResult::Done(self.apply(parsed))
    }

    pub(super) fn apply(&mut self, action: Action) -> StepOutcome {
        let mut terms = RewardTerms::default();
        let message;
        self.egomotion = [0.0; 3];
        let opening = matches!(action, Action::Open(_));
        match action {
            Action::Nav(name) => {
                let Some(ri) = self.receptacle_index(&name) else {
                    return self.invalid(&format!("no receptacle named {name:?}"));
                };
                let new = self.world.receptacles[ri].nav_pose;
                let old = self.world.base_pose;
                let (s, c) = old[2].sin_cos();
                let (dx, dy) = (new[0] - old[0], new[1] - old[1]);
                let mut dyaw = new[2] - old[2];
                while dyaw > std::f32::consts::PI {
                    dyaw -= 2.0 * std::f32::consts::PI;
                }
                while dyaw < -std::f32::consts::PI {
                    dyaw += 2.0 * std::f32::consts::PI;
                }
                self.egomotion = [c * dx + s * dy, -s * dx + c * dy, dyaw];
                self.world.base_pose = new;
                self.world.camera = camera_at(&self.cfg, new);
                self.at = Some(ri);
                if let Some(h) = self.world.holding {
                    let p = self.world.held_position();
                    self.world.objects[h as usize].position_m = p;
                }
                self.update_seen();
                terms.subgoal += self.nav_subgoals(ri);
                message = format!("navigated to the {name}");
            }
            Action::Pick(name) => {
                if self.world.holding.is_some() {
                    return self.invalid("already holding an object");
                }
                let Some(ri) = self.at else {
                    return self.invalid("not at a receptacle");
                };
                let found = (0..self.world.objects.len()).find(|&i| {
                    let o = &self.world.objects[i];
                    self.seen[i] && !o.held && o.receptacle == ri && o.name == name
                });
                let Some(oi) = found else {
                    return self.invalid(&format!("no seen {name:?} here"));
                };
                if !self.accessible(ri) {
                    return self.invalid(&format!(
                        "the {} is closed",
                        self.world.receptacles[ri].name
                    ));
                }
                self.world.holding = Some(oi as u32);
                let p = self.world.held_position();
                let o = &mut self.world.objects[oi];
                o.held = true;
                o.position_m = p;
                if self.goal_of[oi] != self.start_of[oi] {
                    terms.subgoal += self.achieve(SubgoalKind::Pick(oi));
                }
                message = format!("picked the {name}");
            }
            Action::Place(name) => {
                let Some(held) = self.world.holding else {
                    return self.invalid("not holding anything");
                };
                let Some(ri) = self.receptacle_index(&name) else {
                    return self.invalid(&format!("no receptacle named {name:?}"));
                };
                if self.at != Some(ri) {
                    return self.invalid(&format!("not at the {name}"));
                }
                if !self.accessible(ri) {
                    return self.invalid(&format!("the {name} is closed"));
                }
                let oi = held as usize;
                let local = self.free_spot(ri, oi);
                self.world.holding = None;
                let r = &self.world.receptacles[ri];
                let pos = World::rest_position(r, local);
                let o = &mut self.world.objects[oi];
                o.held = false;
                o.receptacle = ri;
                o.local_m = local;
                o.position_m = pos;
                if self.goal_of[oi] == ri && self.goal_of[oi] != self.start_of[oi] {
                    terms.subgoal += self.achieve(SubgoalKind::Place(oi));
                }
                message = format!(
                    "placed the {} {} the {name}",
                    self.world.objects[oi].name,
                    preposition(&name)
                );
                if self.goal_satisfied() {
                    self.success = true;
                    self.done = true;
                    terms.success = self.success_reward();
                }
            }
            Action::Open(name) | Action::Close(name) => {
                let Some(ri) = self.receptacle_index(&name) else {
                    return self.invalid(&format!("no receptacle named {name:?}"));
                };
                if self.at != Some(ri) {
                    return self.invalid(&format!("not at the {name}"));
                }
                if !self.world.receptacles[ri].articulated {
                    return self.invalid(&format!("the {name} does not open"));
                }
                if self.world.receptacles[ri].is_open == opening {
                    return self.invalid(&format!(
                        "the {name} is already {}",
                        if opening { "open" } else { "closed" }
                    ));
                }
                self.world.receptacles[ri].is_open = opening;
                self.world.refresh_receptacle(ri);
                if opening {
                    terms.subgoal += self.achieve(SubgoalKind::Open(ri));
                    self.update_seen();
                }
                message = format!("{} the {name}", if opening { "opened" } else { "closed" });
            }
            Action::Stop => {
                self.done = true;
                self.success = self.goal_satisfied();
                if self.success {
                    terms.success = self.success_reward();
                }
                message = "stopped".to_string();
            }
            Action::Ask(_) => return self.invalid("questions go through step()"),
        }
        self.finish_step(true, message, terms, None)
    }

    /// A free resting spot on receptacle `ri` for object `oi` (deterministic grid search).
    pub(super) fn free_spot(&self, ri: usize, oi: usize) -> [f32; 3] {
        let r = &self.world.receptacles[ri];
        let he = self.world.objects[oi].half_extents_m;
        let (lx, ly) = (
            (r.surface_half_m[0] - he[0]).max(0.0),
            (r.surface_half_m[1] - he[1]).max(0.0),
        );
        let others: Vec<&WorldObject> = self
            .world
            .objects
            .iter()
            .filter(|o| !o.held && o.receptacle == ri && o.id as usize != oi)
            .collect();
        let n = 7;
        for iy in 0..n {
            for ix in 0..n {
                let x = r.surface_offset_m[0] + lx * (2.0 * ix as f32 / (n - 1) as f32 - 1.0);
                let y = r.surface_offset_m[1] + ly * (2.0 * iy as f32 / (n - 1) as f32 - 1.0);
                let free = others.iter().all(|o| {
                    let ho = o.half_extents_m;
                    (o.local_m[0] - x).abs() > he[0] + ho[0] + 0.01
                        || (o.local_m[1] - y).abs() > he[1] + ho[1] + 0.01
                });
                if free {
                    return [x, y, he[2]];
                }
            }
        }
        // A full surface: stack on top of whatever is at the centre.
        let top = others
            .iter()
            .map(|o| o.local_m[2] + o.half_extents_m[2])
            .fold(0.0f32, f32::max);
        [r.surface_offset_m[0], r.surface_offset_m[1], top + he[2]]
    }

    /// The context a judge needs for `question`.
    pub fn judge_context(&self, question: &str) -> JudgeContext {
        let names = self.receptacle_names();
        let mut by_receptacle: BTreeMap<usize, Vec<String>> = BTreeMap::new();
        for o in &self.world.objects {
            if !o.held {
                by_receptacle
                    .entry(o.receptacle)
                    .or_default()
                    .push(o.name.clone());
            }
        }
        let location = |i: usize| {
            let o = &self.world.objects[i];
            if o.held {
                "held by the robot".to_string()
            } else {
                let r = &self.world.receptacles[o.receptacle].name;
                format!("{} the {r}", preposition(r))
            }
        };
        let targets = (0..self.goal_of.len())
            .filter(|&i| self.goal_of[i] != self.start_of[i])
            .map(|i| TargetMeta {
                name: self.world.objects[i].name.clone(),
                current_location: location(i),
                target_location: self.world.receptacles[self.goal_of[i]].name.clone(),
            })
            .collect();
        JudgeContext {
            instruction: self.spec.instruction.clone(),
            receptacles: names.iter().map(|s| s.to_string()).collect(),
            objects_by_receptacle: by_receptacle
                .into_iter()
                .map(|(ri, objs)| (self.world.receptacles[ri].name.clone(), objs))
                .collect(),
            targets,
            history: self.history.clone(),
            question: question.to_string(),
            oracle: self.oracle.clone(),
        }
    }

    /// The success term: r1, or r1 times the ARS factor when `success_scaled_by_ars` is on.
    fn success_reward(&self) -> f32 {
        let r = &self.cfg.reward;
        if !r.success_scaled_by_ars {
            return r.success;
        }
        let useful = self.judged_useful;
        let factor = crate::score::ars(true, self.k, useful, self.questions.saturating_sub(useful));
        r.success * factor as f32
    }

    /// Completes a pending `ask(...)` with the judge's verdict.
    pub fn complete_ask(&mut self, verdict: &Verdict) -> StepOutcome {
        let Some(question) = self.pending_question.take() else {
            return self.invalid("no question is waiting for an answer");
        };
        // The exact oracle tracks hypotheses (and the metrics) whatever judge answered;
        // the reward follows the verdict.
        let exact = evaluate(&self.oracle, &question);
        if let Some(slot) = exact.slot {
            self.oracle.slots[slot].remaining = exact.remaining_after.clone();
        }
        self.questions += 1;
        if exact.useful {
            self.q_relevant += 1;
        } else {
            self.q_irrelevant += 1;
        }
        let mut terms = RewardTerms::default();
        if verdict.useful {
            self.judged_useful += 1;
        }
        if self.questions > self.budget {
            terms.over_budget = -self.cfg.reward.over_budget;
        } else if verdict.useful && self.k > 0 {
            terms.useful = self.cfg.reward.useful_total / self.k as f32;
        }
        if !verdict.useful {
            terms.over_budget -= self.cfg.reward.irrelevant_penalty;
        }
        self.history.push(QaTurn {
            question: question.clone(),
            answer: verdict.answer.clone(),
            useful: verdict.useful,
        });
        self.last_answer = Some(verdict.answer.clone());
        self.finish_step(
            true,
            format!("asked: {question}"),
            terms,
            Some(verdict.answer.clone()),
        )
    }

    /// Steps, answering questions with the exact oracle in-process.
    pub fn step_with_oracle(&mut self, action: &str) -> StepOutcome {
        match self.step(action) {
            StepResult::Done(outcome) => outcome,
            StepResult::NeedsJudge(_) => {
                let question = self.pending_question.clone().unwrap_or_default();
                let e = evaluate(&self.oracle, &question);
                self.complete_ask(&Verdict {
                    answer: e.answer,
                    useful: e.useful,
                })
            }
        }
    }
}
