//! Runtime choice of the instruction set: AVX-512F, else AVX2+FMA, else the portable code.
//! `kern.rs` instantiates each kernel once per ISA with that ISA's `#[target_feature]`, so the
//! build needs no `-C target-cpu` and runs anywhere; this module picks one at run time.

use super::kern::{self, DxOut, Geom, InKind};
use std::cell::Cell;
use std::sync::OnceLock;

/// An instruction set the kernels are compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// 512-bit vectors (AVX-512F).
    Avx512,
    /// 256-bit vectors with FMA (AVX2 + FMA).
    Avx2,
    /// Baseline target (SSE2 on x86-64), no FMA.
    Portable,
}

thread_local! {
    /// The forced ISA of this thread (0: none). Per thread, not global: every op reads it on
    /// the thread that calls it, before it fans out to rayon, so a test that forces one ISA
    /// cannot change the bits of a test running beside it.
    static FORCED: Cell<u8> = const { Cell::new(0) };
}

/// What this CPU supports best.
pub fn detected() -> Isa {
    static D: OnceLock<Isa> = OnceLock::new();
    *D.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            if is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                return Isa::Avx2;
            }
        }
        Isa::Portable
    })
}

/// The instruction set the kernels use now: [`detected`] unless [`force`]d.
pub fn current() -> Isa {
    match FORCED.with(Cell::get) {
        1 => Isa::Avx512,
        2 => Isa::Avx2,
        3 => Isa::Portable,
        _ => detected(),
    }
}

/// Forces an instruction set on the calling thread (for tests and comparisons; the ops it
/// calls use it, whatever rayon thread runs their chunks), or back to detection with `None`.
/// Forcing one the CPU lacks falls back to what [`detected`] allows.
pub fn force(isa: Option<Isa>) {
    let v = match isa {
        None => 0,
        Some(i) if !supported(i) => 0,
        Some(Isa::Avx512) => 1,
        Some(Isa::Avx2) => 2,
        Some(Isa::Portable) => 3,
    };
    FORCED.with(|f| f.set(v));
}

fn supported(i: Isa) -> bool {
    matches!(
        (i, detected()),
        (Isa::Portable, _) | (Isa::Avx2, Isa::Avx2 | Isa::Avx512) | (Isa::Avx512, Isa::Avx512)
    )
}

/// Generates a dispatcher `$name(isa, args)` over the three instantiations of `$kern`.
macro_rules! dispatch {
    ($name:ident => $kern:ident ( $($a:ident : $t:ty),* )) => {
        /// Runs the kernel of the same name in `kern.rs` on `isa`.
        ///
        /// # Safety
        /// Pointers must be valid as the kernel documents; `isa` must be supported.
        #[allow(clippy::too_many_arguments)]
        pub(crate) unsafe fn $name(isa: Isa, $($a: $t),*) {
            unsafe {
                match isa {
                    #[cfg(target_arch = "x86_64")]
                    Isa::Avx512 => kern::avx512::$kern($($a),*),
                    #[cfg(target_arch = "x86_64")]
                    Isa::Avx2 => kern::avx2::$kern($($a),*),
                    _ => kern::portable::$kern($($a),*),
                }
            }
        }
    };
}

dispatch!(fwd_sample => fwd_sample(x: *const f32, kind: InKind, g: Geom, wp: *const f32,
    bias: *const f32, out: *mut f32, relu: bool));
dispatch!(dw_sample => dw_sample(x: *const f32, kind: InKind, g: Geom, dyp: *const f32,
    dw: *mut f32, db: *mut f32));
dispatch!(dx_sample => dx_sample(g: Geom, dyp: *const f32, wt: *const f32, out: DxOut));
