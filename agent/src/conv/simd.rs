//! A 16-lane f32 vector, the unit every convolution kernel computes in: one vector holds the
//! 16 channels of one pixel. Three implementations: AVX-512F (one `__m512`), AVX2+FMA (two
//! `__m256`) and a portable array the compiler vectorises for the baseline target. The
//! kernels (`kern.rs`) are instantiated once per type with every function carrying the same
//! `#[target_feature]`, so that the whole loop nest inlines into straight vector code.

// Each type has the same inherent methods (no trait: trait methods cannot carry
// `#[target_feature]`, and without it the intrinsics are not inlined into the kernels):
// zero, splat (all lanes x), load / store (16 floats, unaligned), fma (a·b + c, fused where
// the ISA has FMA), add, relu (max(x, 0)), mask_pos (x where y > 0, else 0: the ReLU's
// backward given its output y). All are `unsafe`: the caller guarantees the CPU features
// and that pointers are valid for 16 floats.

#[cfg(target_arch = "x86_64")]
pub(crate) use x86::{Avx2, Avx512};

#[cfg(target_arch = "x86_64")]
#[allow(unused_unsafe)] // most intrinsics are safe inside #[target_feature] functions
mod x86 {
    use std::arch::x86_64::*;

    /// One AVX-512 register.
    #[derive(Clone, Copy)]
    pub(crate) struct Avx512(__m512);

    impl Avx512 {
        #[inline]
        #[target_feature(enable = "avx512f")]
        pub(crate) unsafe fn zero() -> Self {
            unsafe { Avx512(_mm512_setzero_ps()) }
        }
        #[inline]
        #[target_feature(enable = "avx512f")]
        pub(crate) unsafe fn splat(x: f32) -> Self {
            unsafe { Avx512(_mm512_set1_ps(x)) }
        }
        #[inline]
        #[target_feature(enable = "avx512f")]
        pub(crate) unsafe fn load(p: *const f32) -> Self {
            unsafe { Avx512(_mm512_loadu_ps(p)) }
        }
        #[inline]
        #[target_feature(enable = "avx512f")]
        pub(crate) unsafe fn store(self, p: *mut f32) {
            unsafe { _mm512_storeu_ps(p, self.0) }
        }
        #[inline]
        #[target_feature(enable = "avx512f")]
        pub(crate) unsafe fn fma(a: Self, b: Self, c: Self) -> Self {
            unsafe { Avx512(_mm512_fmadd_ps(a.0, b.0, c.0)) }
        }
        #[inline]
        #[target_feature(enable = "avx512f")]
        pub(crate) unsafe fn add(a: Self, b: Self) -> Self {
            unsafe { Avx512(_mm512_add_ps(a.0, b.0)) }
        }
        #[inline]
        #[target_feature(enable = "avx512f")]
        pub(crate) unsafe fn relu(self) -> Self {
            unsafe { Avx512(_mm512_max_ps(self.0, _mm512_setzero_ps())) }
        }
        #[inline]
        #[target_feature(enable = "avx512f")]
        pub(crate) unsafe fn mask_pos(self, y: Self) -> Self {
            unsafe {
                let m = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(y.0, _mm512_setzero_ps());
                Avx512(_mm512_maskz_mov_ps(m, self.0))
            }
        }
    }

    /// Two AVX2 registers.
    #[derive(Clone, Copy)]
    pub(crate) struct Avx2(__m256, __m256);

    impl Avx2 {
        #[inline]
        #[target_feature(enable = "avx2,fma")]
        pub(crate) unsafe fn zero() -> Self {
            unsafe { Avx2(_mm256_setzero_ps(), _mm256_setzero_ps()) }
        }
        #[inline]
        #[target_feature(enable = "avx2,fma")]
        pub(crate) unsafe fn splat(x: f32) -> Self {
            unsafe {
                let v = _mm256_set1_ps(x);
                Avx2(v, v)
            }
        }
        #[inline]
        #[target_feature(enable = "avx2,fma")]
        pub(crate) unsafe fn load(p: *const f32) -> Self {
            unsafe { Avx2(_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8))) }
        }
        #[inline]
        #[target_feature(enable = "avx2,fma")]
        pub(crate) unsafe fn store(self, p: *mut f32) {
            unsafe {
                _mm256_storeu_ps(p, self.0);
                _mm256_storeu_ps(p.add(8), self.1);
            }
        }
        #[inline]
        #[target_feature(enable = "avx2,fma")]
        pub(crate) unsafe fn fma(a: Self, b: Self, c: Self) -> Self {
            unsafe {
                Avx2(
                    _mm256_fmadd_ps(a.0, b.0, c.0),
                    _mm256_fmadd_ps(a.1, b.1, c.1),
                )
            }
        }
        #[inline]
        #[target_feature(enable = "avx2,fma")]
        pub(crate) unsafe fn add(a: Self, b: Self) -> Self {
            unsafe { Avx2(_mm256_add_ps(a.0, b.0), _mm256_add_ps(a.1, b.1)) }
        }
        #[inline]
        #[target_feature(enable = "avx2,fma")]
        pub(crate) unsafe fn relu(self) -> Self {
            unsafe {
                let z = _mm256_setzero_ps();
                Avx2(_mm256_max_ps(self.0, z), _mm256_max_ps(self.1, z))
            }
        }
        #[inline]
        #[target_feature(enable = "avx2,fma")]
        pub(crate) unsafe fn mask_pos(self, y: Self) -> Self {
            unsafe {
                let z = _mm256_setzero_ps();
                Avx2(
                    _mm256_and_ps(self.0, _mm256_cmp_ps::<_CMP_GT_OQ>(y.0, z)),
                    _mm256_and_ps(self.1, _mm256_cmp_ps::<_CMP_GT_OQ>(y.1, z)),
                )
            }
        }
    }
}

/// The portable fallback: a plain array, vectorised by the compiler for the baseline target.
#[derive(Clone, Copy)]
pub(crate) struct Portable([f32; 16]);

impl Portable {
    #[inline(always)]
    pub(crate) unsafe fn zero() -> Self {
        Portable([0.0; 16])
    }
    #[inline(always)]
    pub(crate) unsafe fn splat(x: f32) -> Self {
        Portable([x; 16])
    }
    #[inline(always)]
    pub(crate) unsafe fn load(p: *const f32) -> Self {
        unsafe { Portable(std::ptr::read_unaligned(p as *const [f32; 16])) }
    }
    #[inline(always)]
    pub(crate) unsafe fn store(self, p: *mut f32) {
        unsafe { std::ptr::write_unaligned(p as *mut [f32; 16], self.0) }
    }
    #[inline(always)]
    pub(crate) unsafe fn fma(a: Self, b: Self, c: Self) -> Self {
        Portable(std::array::from_fn(|i| c.0[i] + a.0[i] * b.0[i]))
    }
    #[inline(always)]
    pub(crate) unsafe fn add(a: Self, b: Self) -> Self {
        Portable(std::array::from_fn(|i| a.0[i] + b.0[i]))
    }
    #[inline(always)]
    pub(crate) unsafe fn relu(self) -> Self {
        Portable(self.0.map(|x| x.max(0.0)))
    }
    #[inline(always)]
    pub(crate) unsafe fn mask_pos(self, y: Self) -> Self {
        Portable(std::array::from_fn(|i| {
            if y.0[i] > 0.0 { self.0[i] } else { 0.0 }
        }))
    }
}
