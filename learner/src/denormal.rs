//! Subnormal floats flushed to zero on the learner's threads: libtorch's
//! `set_flush_denormal(true)`, which tch does not expose.

/// Sets (or with `on` false clears) FTZ and DAZ in the calling thread's MXCSR, so float
/// math turns subnormal inputs and results into 0 instead of taking x86's slow microcode
/// path on them (a policy's small activations and gradients reach that range). Per
/// thread, as libtorch's switch is. Returns whether the mode could be set (false off
/// x86-64, where nothing is changed).
pub fn flush_denormals(on: bool) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        // FTZ (bit 15) and DAZ (bit 6).
        const FTZ_DAZ: u32 = 0x8040;
        // The intrinsics are deprecated in favour of inline assembly; they still do
        // exactly this one register update.
        #[allow(deprecated)]
        // SAFETY: writes only this thread's floating-point control bits; no memory.
        unsafe {
            use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
            let csr = _mm_getcsr();
            _mm_setcsr(if on { csr | FTZ_DAZ } else { csr & !FTZ_DAZ });
        }
        true
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = on;
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn subnormals_become_zero_on_this_thread_only() {
        let tiny = std::hint::black_box(f32::MIN_POSITIVE);
        let other = std::thread::Builder::new()
            .name("ftz-test".into())
            .spawn(move || {
                assert!(super::flush_denormals(true));
                let flushed = std::hint::black_box(tiny) / std::hint::black_box(4.0f32);
                super::flush_denormals(false);
                let kept = std::hint::black_box(tiny) / std::hint::black_box(4.0f32);
                (flushed, kept)
            })
            .unwrap()
            .join()
            .unwrap();
        assert_eq!(other.0, 0.0, "flushed where it was set");
        assert!(other.1 > 0.0, "kept once cleared");
        let here = tiny / std::hint::black_box(4.0f32);
        assert!(here > 0.0 && !here.is_normal(), "kept elsewhere: {here}");
    }
}
