//! Service names derived from a run id, so two runs on one host never collide even when
//! they share an iceoryx2 prefix.

use iceoryx2::prelude::ServiceName;

const MAX_RUN_ID_LEN: usize = 64;

#[derive(Debug, thiserror::Error)]
pub enum NameError {
    #[error("run id {run_id:?} is invalid: use 1..={MAX_RUN_ID_LEN} characters of [A-Za-z0-9_-]")]
    InvalidRunId { run_id: String },
    #[error("service name {name:?} is not a valid iceoryx2 service name")]
    InvalidServiceName { name: String },
}

/// The names of every service of one run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    run_id: String,
}

impl ServiceNames {
    pub fn for_run(run_id: &str) -> Result<ServiceNames, NameError> {
        let valid = !run_id.is_empty()
            && run_id.len() <= MAX_RUN_ID_LEN
            && run_id
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !valid {
            return Err(NameError::InvalidRunId {
                run_id: run_id.to_string(),
            });
        }
        Ok(ServiceNames {
            run_id: run_id.to_string(),
        })
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// Observation frames of every actor (many publishers, learner + broker subscribe).
    pub fn obs(&self) -> String {
        format!("askact/{}/obs", self.run_id)
    }
    /// Actions for one actor's envs (learner publishes, the actor + broker subscribe).
    pub fn action(&self, actor_id: u32) -> String {
        format!("askact/{}/actor/{actor_id}/action", self.run_id)
    }
    /// Actors announce themselves, their envs and their frame layout here.
    pub fn announce(&self) -> String {
        format!("askact/{}/announce", self.run_id)
    }
    /// Question judging (request–response: actors are clients, the broker serves).
    pub fn judge(&self) -> String {
        format!("askact/{}/judge", self.run_id)
    }
    /// Wakes the learner's gather loop (obs published, actor announced).
    pub fn learner_inbox(&self) -> String {
        format!("askact/{}/learner/inbox", self.run_id)
    }
    /// Wakes the broker (judge request sent, obs published for logging).
    pub fn broker_inbox(&self) -> String {
        format!("askact/{}/broker/inbox", self.run_id)
    }
    /// Wakes one actor (actions published, judge response sent).
    pub fn actor_inbox(&self, actor_id: u32) -> String {
        format!("askact/{}/actor/{actor_id}/inbox", self.run_id)
    }
}

/// Converts one of the names above into an iceoryx2 service name.
pub fn service_name(name: &str) -> Result<ServiceName, NameError> {
    ServiceName::new(name).map_err(|_| NameError::InvalidServiceName {
        name: name.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_differ_between_runs_and_are_valid() {
        let a = ServiceNames::for_run("run-a").unwrap();
        let b = ServiceNames::for_run("run-b").unwrap();
        assert_ne!(a.obs(), b.obs());
        for name in [
            a.obs(),
            a.action(3),
            a.announce(),
            a.judge(),
            a.learner_inbox(),
            a.broker_inbox(),
            a.actor_inbox(7),
        ] {
            service_name(&name).unwrap();
        }
        assert_ne!(a.action(1), a.action(2));
    }

    #[test]
    fn rejects_bad_run_ids() {
        for bad in ["", "a/b", "spa ce", &"r".repeat(MAX_RUN_ID_LEN + 1)] {
            assert!(ServiceNames::for_run(bad).is_err(), "{bad:?} accepted");
        }
    }
}
