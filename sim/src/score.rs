//! The paper's per-episode scores (§5), in one place for every caller: the env's own
//! metrics and the learner's rollout statistics.

/// ARS = success / (1 + |relevant − K| + irrelevant): 1 for a success that asked exactly
/// the K questions it needed, less for each missing, extra or irrelevant one, 0 on failure.
pub fn ars(success: bool, k: u32, relevant: u32, irrelevant: u32) -> f64 {
    if !success {
        return 0.0;
    }
    let off = (f64::from(relevant) - f64::from(k)).abs();
    1.0 / (1.0 + off + f64::from(irrelevant))
}

/// QR = questions asked / max(K, 1): a K = 0 episode counts its questions as they are.
pub fn question_ratio(asked: u32, k: u32) -> f64 {
    f64::from(asked) / f64::from(k.max(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ars_falls_with_each_missing_extra_or_irrelevant_question() {
        assert_eq!(ars(true, 2, 2, 0), 1.0);
        assert_eq!(ars(true, 2, 1, 0), 0.5);
        assert_eq!(ars(true, 2, 3, 0), 0.5);
        assert_eq!(ars(true, 2, 2, 2), 1.0 / 3.0);
        assert_eq!(ars(false, 0, 0, 0), 0.0);
        assert_eq!(question_ratio(3, 0), 3.0);
        assert_eq!(question_ratio(1, 2), 0.5);
    }
}
