//! An episode's identity on the wire and in logs: its split's code and the hash of its
//! spec, so a log writer that regenerates the pool can check it has the actor's episode.

use crate::episode::{EpisodeSpec, Split};

/// The wire code of a split (`shm_schema::episode_split`).
pub fn split_code(split: Split) -> u32 {
    match split {
        Split::Train => shm_schema::episode_split::TRAIN,
        Split::UnseenScenes => shm_schema::episode_split::UNSEEN_SCENES,
        Split::UnseenTasks => shm_schema::episode_split::UNSEEN_TASKS,
    }
}

/// The split of a wire code; `None` for `NONE` or an unknown code.
pub fn split_of_code(code: u32) -> Option<Split> {
    match code {
        shm_schema::episode_split::TRAIN => Some(Split::Train),
        shm_schema::episode_split::UNSEEN_SCENES => Some(Split::UnseenScenes),
        shm_schema::episode_split::UNSEEN_TASKS => Some(Split::UnseenTasks),
        _ => None,
    }
}

/// The hash that identifies a spec on the wire and in logs.
pub fn spec_hash(spec: &EpisodeSpec) -> u64 {
    // Serialising plain data cannot fail; an empty hash input would only weaken the check.
    shm_schema::fnv1a64(&serde_json::to_vec(spec).unwrap_or_default())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_split_round_trips_through_its_code_and_none_is_no_split() {
        for split in Split::ALL {
            assert_eq!(split_of_code(split_code(split)), Some(split));
        }
        assert_eq!(split_of_code(shm_schema::episode_split::NONE), None);
        assert_eq!(split_of_code(u32::MAX), None);
    }
}
