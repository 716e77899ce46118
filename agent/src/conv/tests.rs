//! Gradient checks against candle's own conv2d: outputs and gradients (input, weight, bias)
//! within 1e-4 on random data, for every layer shape of the network at 3×64×64 and at an odd
//! size, batch 1 and 64, on every instruction set this CPU has.

use super::*;
use candle_core::{Device, Tensor, Var};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

fn rand_t(rng: &mut Pcg64Mcg, shape: &[usize], scale: f32) -> Tensor {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n)
        .map(|_| rng.random_range(-1.0f32..1.0) * scale)
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

/// Max |a-b| relative to max(1, max |b|): 1e-4 absolute for values of order one.
fn rel_diff(a: &Tensor, b: &Tensor) -> f32 {
    let m = b
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    max_diff(a, b) / m.max(1.0)
}

fn min_abs(t: &Tensor) -> f32 {
    t.abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .min(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

/// A ReLU input within rounding of zero makes the two implementations' masks disagree there,
/// a legitimate tie that changes a gradient by O(1): random data is redrawn until every
/// pre-activation is at least this far from zero.
const TIE: f32 = 1e-6;

/// The ISAs this CPU runs, to force one by one. Forcing holds for the calling thread only
/// (`isa::force`), so these tests run beside each other and beside the learner's bit-exactness
/// tests.
fn isas() -> Vec<Isa> {
    let mut v = vec![Isa::Portable];
    match detected_isa() {
        Isa::Avx512 => v.extend([Isa::Avx2, Isa::Avx512]),
        Isa::Avx2 => v.push(Isa::Avx2),
        Isa::Portable => {}
    }
    v
}

/// The layer shapes of the paper's encoder on a c×h×w image: (c_in, h, w) of each layer.
fn layer_shapes(c: usize, mut h: usize, mut w: usize) -> Vec<(usize, usize, usize)> {
    let mut v = Vec::new();
    let mut ci = c;
    for _ in 0..4 {
        v.push((ci, h, w));
        h = out_dim(h);
        w = out_dim(w);
        ci = 16;
    }
    v
}

/// One layer, both dim orders, with and without ReLU, input gradient on or off.
fn check_layer(seed: u64, n: usize, c: usize, h: usize, w: usize, spec: Spec, need_dx: bool) {
    let (x0, w0, b0, gy) = (0..100)
        .map(|t| {
            let mut rng = Pcg64Mcg::seed_from_u64(seed + 7919 * t);
            let x0 = rand_t(&mut rng, &[n, c, h, w], 1.0);
            let w0 = rand_t(&mut rng, &[16, c, 3, 3], 0.3);
            let b0 = rand_t(&mut rng, &[16], 0.3);
            let gy = rand_t(&mut rng, &[n, 16, out_dim(h), out_dim(w)], 1.0);
            (x0, w0, b0, gy)
        })
        .find(|(x, w, b, _)| !spec.relu || min_abs(&reference_conv3x3s2(x, w, b).unwrap()) >= TIE)
        .expect("data without ReLU ties");

    // reference
    let xr = Var::from_tensor(&x0).unwrap();
    let wr = Var::from_tensor(&w0).unwrap();
    let br = Var::from_tensor(&b0).unwrap();
    let mut yr = reference_conv3x3s2(xr.as_tensor(), wr.as_tensor(), br.as_tensor()).unwrap();
    if spec.relu {
        yr = yr.relu().unwrap();
    }
    let gr = (&yr * &gy).unwrap().sum_all().unwrap().backward().unwrap();

    // ours, in the requested dim orders
    let xv = Var::from_tensor(&match spec.input {
        Order::Nchw => x0.clone(),
        Order::Nhwc => x0.permute((0, 2, 3, 1)).unwrap().contiguous().unwrap(),
    })
    .unwrap();
    let xin = if need_dx {
        xv.as_tensor().clone()
    } else {
        xv.as_tensor().detach()
    };
    let wv = Var::from_tensor(&w0).unwrap();
    let bv = Var::from_tensor(&b0).unwrap();
    let y = conv3x3s2_with(&xin, wv.as_tensor(), bv.as_tensor(), spec).unwrap();
    let y_nchw = match spec.output {
        Order::Nchw => y.clone(),
        Order::Nhwc => y.permute((0, 3, 1, 2)).unwrap(),
    };
    let what = format!("n={n} c={c} {h}×{w} {spec:?} dx={need_dx}");
    assert!(
        rel_diff(&y_nchw, &yr) < 1e-4,
        "forward {what}: {}",
        rel_diff(&y_nchw, &yr)
    );
    let g = (&y_nchw * &gy)
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
    let dw = g.get(wv.as_tensor()).expect("weight grad");
    let db = g.get(bv.as_tensor()).expect("bias grad");
    assert!(
        rel_diff(dw, gr.get(wr.as_tensor()).unwrap()) < 1e-4,
        "dw {what}"
    );
    assert!(
        rel_diff(db, gr.get(br.as_tensor()).unwrap()) < 1e-4,
        "db {what}"
    );
    match g.get(xv.as_tensor()) {
        Some(dx) => {
            assert!(need_dx, "input gradient computed though not needed: {what}");
            let dx = match spec.input {
                Order::Nchw => dx.clone(),
                Order::Nhwc => dx.permute((0, 3, 1, 2)).unwrap(),
            };
            assert!(
                rel_diff(&dx, gr.get(xr.as_tensor()).unwrap()) < 1e-4,
                "dx {what}"
            );
        }
        None => assert!(!need_dx, "no input gradient: {what}"),
    }
}

#[test]
fn every_layer_matches_candle_conv2d() {
    for isa in isas() {
        force_isa(Some(isa));
        for (c0, h0, w0) in [(3, 64, 64), (3, 37, 53)] {
            for (l, (c, h, w)) in layer_shapes(c0, h0, w0).into_iter().enumerate() {
                for n in [1, 64] {
                    let seed = (l * 100 + n + h0) as u64;
                    // the network's way: NCHW image in (no input gradient), NHWC between layers
                    let spec = Spec {
                        input: if l == 0 { Order::Nchw } else { Order::Nhwc },
                        output: Order::Nhwc,
                        relu: true,
                    };
                    check_layer(seed, n, c, h, w, spec, l > 0);
                    // the plain NCHW API, input gradient always
                    check_layer(seed + 1, n, c, h, w, Spec::default(), true);
                }
            }
        }
    }
    force_isa(None);
}

#[test]
fn orders_relu_and_odd_sizes_match() {
    for isa in isas() {
        force_isa(Some(isa));
        for (c, h, w) in [(16, 3, 3), (16, 4, 5), (3, 9, 8), (1, 11, 7), (5, 6, 13)] {
            for input in [Order::Nchw, Order::Nhwc] {
                for output in [Order::Nchw, Order::Nhwc] {
                    for relu in [false, true] {
                        for dx in [false, true] {
                            check_layer(
                                7,
                                3,
                                c,
                                h,
                                w,
                                Spec {
                                    input,
                                    output,
                                    relu,
                                },
                                dx,
                            );
                        }
                    }
                }
            }
        }
    }
    force_isa(None);
}

#[test]
fn stack_matches_candle_encoder() {
    for isa in isas() {
        force_isa(Some(isa));
        for (c, h, w) in [(3, 64, 64), (3, 37, 53), (1, 31, 40)] {
            for n in [1, 64] {
                for need_dx in [false, true] {
                    let (mut rng, x0, params) = (0..100)
                        .map(|t| {
                            let mut rng = Pcg64Mcg::seed_from_u64((n + h) as u64 + 7919 * t);
                            let x0 = rand_t(&mut rng, &[n, c, h, w], 1.0);
                            let params: Vec<(Var, Var)> = layer_shapes(c, h, w)
                                .iter()
                                .map(|&(ci, _, _)| {
                                    (
                                        Var::from_tensor(&rand_t(&mut rng, &[16, ci, 3, 3], 0.4))
                                            .unwrap(),
                                        Var::from_tensor(&rand_t(&mut rng, &[16], 0.1)).unwrap(),
                                    )
                                })
                                .collect();
                            (rng, x0, params)
                        })
                        .find(|(_, x0, params)| {
                            let mut y = x0.clone();
                            params.iter().all(|(w, b)| {
                                let pre =
                                    reference_conv3x3s2(&y, w.as_tensor(), b.as_tensor()).unwrap();
                                y = pre.relu().unwrap();
                                min_abs(&pre) >= TIE
                            })
                        })
                        .expect("data without ReLU ties");
                    let xv = Var::from_tensor(&x0).unwrap();
                    let x = if need_dx {
                        xv.as_tensor().clone()
                    } else {
                        xv.as_tensor().detach()
                    };
                    let mut yr = x.clone();
                    for (wv, bv) in &params {
                        yr = reference_conv3x3s2(&yr, wv.as_tensor(), bv.as_tensor())
                            .unwrap()
                            .relu()
                            .unwrap();
                    }
                    let yr = yr.flatten_from(1).unwrap();
                    let layers: Vec<(&Tensor, &Tensor)> = params
                        .iter()
                        .map(|(w, b)| (w.as_tensor(), b.as_tensor()))
                        .collect();
                    let y = conv_stack(&x, &layers).unwrap();
                    let what = format!("{isa:?} n={n} {c}×{h}×{w} dx={need_dx}");
                    assert!(rel_diff(&y, &yr) < 1e-4, "forward {what}");
                    let gy = rand_t(&mut rng, y.dims(), 1.0);
                    let gr = (&yr * &gy).unwrap().sum_all().unwrap().backward().unwrap();
                    let g = (&y * &gy).unwrap().sum_all().unwrap().backward().unwrap();
                    for (l, (wv, bv)) in params.iter().enumerate() {
                        let dw = g.get(wv.as_tensor()).unwrap();
                        let db = g.get(bv.as_tensor()).unwrap();
                        let e = rel_diff(dw, gr.get(wv.as_tensor()).unwrap());
                        assert!(e < 1e-4, "dw layer {l} {what}: {e}");
                        let e = rel_diff(db, gr.get(bv.as_tensor()).unwrap());
                        assert!(e < 1e-4, "db layer {l} {what}: {e}");
                    }
                    match g.get(xv.as_tensor()) {
                        Some(dx) => {
                            assert!(need_dx);
                            assert!(
                                rel_diff(dx, gr.get(xv.as_tensor()).unwrap()) < 1e-4,
                                "dx {what}"
                            );
                        }
                        None => assert!(!need_dx, "missing dx {what}"),
                    }
                }
            }
        }
    }
    force_isa(None);
}

#[test]
fn no_gradient_means_no_graph() {
    let mut rng = Pcg64Mcg::seed_from_u64(1);
    let x = rand_t(&mut rng, &[2, 3, 9, 9], 1.0);
    let w = rand_t(&mut rng, &[16, 3, 3, 3], 1.0);
    let b = rand_t(&mut rng, &[16], 1.0);
    assert!(!conv3x3s2(&x, &w, &b).unwrap().track_op());
    assert!(!conv_stack(&x, &[(&w, &b)]).unwrap().track_op());
}

#[test]
fn other_channel_counts_fall_back_to_candle() {
    let mut rng = Pcg64Mcg::seed_from_u64(2);
    let x = rand_t(&mut rng, &[2, 3, 9, 9], 1.0);
    let w = rand_t(&mut rng, &[8, 3, 3, 3], 1.0);
    let b = rand_t(&mut rng, &[8], 1.0);
    let y = conv3x3s2(&x, &w, &b).unwrap();
    assert!(max_diff(&y, &reference_conv3x3s2(&x, &w, &b).unwrap()) < 1e-5);
}

/// CPU seconds used by this thread so far (from /proc, 10 ms ticks).
fn thread_cpu_s() -> f64 {
    let s = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
    let f: Vec<&str> = s.rsplit(')').next().unwrap().split_whitespace().collect();
    // fields after the command: state is f[0]; utime is field 14 overall → f[11]
    (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
}

/// Single-thread throughput of each kernel on the network's layer shapes at batch 64, in
/// GFLOP/s of thread CPU time (robust to other load on the machine). A benchmark, not a
/// test: `cargo test --release -p l2d-agent kernel_throughput -- --ignored --nocapture`.
#[test]
#[ignore]
fn kernel_throughput() {
    use super::kern::{Geom, InKind};
    let isa = current_isa();
    let n = 64;
    for (l, (c, h, w)) in layer_shapes(3, 64, 64).into_iter().enumerate() {
        let g = Geom::new(h, w);
        let kind = if l == 0 {
            InKind::Planar {
                c,
                sc: h * w,
                sh: w,
            }
        } else {
            InKind::Nhwc16 { sh: w * 16 }
        };
        let xs = vec![0.5f32; n * c * h * w];
        let wp = vec![0.01f32; 9 * c * 16];
        let b = [0.0f32; 16];
        let q = g.oh * g.ow * 16;
        let mut y = vec![0.0f32; n * q];
        let dyp = vec![0.1f32; g.padded_len()];
        let mut dw = vec![0.0f32; 9 * c * 16];
        let mut db = [0.0f32; 16];
        let mut dx = vec![0.0f32; (h + 2) * (w + 2) * 16];
        let flop = 2.0 * (g.oh * g.ow * 16 * 9 * c * n) as f64;
        let time = |f: &mut dyn FnMut()| {
            let (t0, w0) = (thread_cpu_s(), std::time::Instant::now());
            let mut reps = 0;
            while w0.elapsed().as_secs_f64() < 1.0 {
                f();
                reps += 1;
            }
            let cpu = thread_cpu_s() - t0;
            (
                flop * reps as f64 / cpu / 1e9,
                flop * reps as f64 / w0.elapsed().as_secs_f64() / 1e9,
            )
        };
        let xin = |i: usize| xs[i * c * h * w..].as_ptr();
        let fwd = time(&mut || unsafe {
            for i in 0..n {
                super::isa::fwd_sample(
                    isa,
                    xin(i),
                    kind,
                    g,
                    wp.as_ptr(),
                    b.as_ptr(),
                    y[i * q..].as_mut_ptr(),
                    true,
                );
            }
        });
        let dwt = time(&mut || unsafe {
            for i in 0..n {
                super::isa::dw_sample(
                    isa,
                    xin(i),
                    kind,
                    g,
                    dyp.as_ptr(),
                    dw.as_mut_ptr(),
                    db.as_mut_ptr(),
                );
            }
        });
        let dxt = if c == 16 {
            let wt = vec![0.01f32; 9 * 256];
            let m = vec![1.0f32; h * w * 16];
            time(&mut || unsafe {
                for _ in 0..n {
                    super::isa::dx_sample(
                        isa,
                        g,
                        dyp.as_ptr(),
                        wt.as_ptr(),
                        super::kern::DxOut::nhwc16(dx.as_mut_ptr(), (w + 2) * 16, Some(m.as_ptr())),
                    );
                }
            })
        } else {
            (0.0, 0.0)
        };
        eprintln!(
            "{isa:?} layer {l} {c}×{h}×{w}: GFLOP/s cpu (wall) fwd {:.1} ({:.1}) dw {:.1} ({:.1}) dx {:.1} ({:.1})",
            fwd.0, fwd.1, dwt.0, dwt.1, dxt.0, dxt.1
        );
    }
}

fn check_transpose(
    seed: u64,
    n: usize,
    h: usize,
    w: usize,
    c_out: usize,
    pad: (usize, usize),
    spec: Spec,
) {
    let (x0, w0, b0) = (0..100)
        .map(|t| {
            let mut rng = Pcg64Mcg::seed_from_u64(seed + 7919 * t);
            let x0 = rand_t(&mut rng, &[n, 16, h, w], 1.0);
            let w0 = rand_t(&mut rng, &[16, c_out, 3, 3], 0.3);
            let b0 = rand_t(&mut rng, &[c_out], 0.3);
            (x0, w0, b0)
        })
        .find(|(x, w, b)| {
            !spec.relu || min_abs(&reference_conv_transpose3x3s2(x, w, b, pad).unwrap()) >= TIE
        })
        .expect("data without ReLU ties");
    let xr = Var::from_tensor(&x0).unwrap();
    let wr = Var::from_tensor(&w0).unwrap();
    let br = Var::from_tensor(&b0).unwrap();
    let mut yr =
        reference_conv_transpose3x3s2(xr.as_tensor(), wr.as_tensor(), br.as_tensor(), pad).unwrap();
    if spec.relu {
        yr = yr.relu().unwrap();
    }
    assert_eq!(yr.dims(), [n, c_out, 2 * h + 1 + pad.0, 2 * w + 1 + pad.1]);
    let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 99);
    let gy = rand_t(&mut rng, yr.dims(), 1.0);
    let gr = (&yr * &gy).unwrap().sum_all().unwrap().backward().unwrap();

    let xv = Var::from_tensor(&match spec.input {
        Order::Nchw => x0.clone(),
        Order::Nhwc => x0.permute((0, 2, 3, 1)).unwrap().contiguous().unwrap(),
    })
    .unwrap();
    let wv = Var::from_tensor(&w0).unwrap();
    let bv = Var::from_tensor(&b0).unwrap();
    let y = conv_transpose3x3s2_with(xv.as_tensor(), wv.as_tensor(), bv.as_tensor(), pad, spec)
        .unwrap();
    let y = match spec.output {
        Order::Nchw => y,
        Order::Nhwc => y.permute((0, 3, 1, 2)).unwrap(),
    };
    let what = format!("n={n} {h}×{w} c_out={c_out} pad={pad:?} {spec:?}");
    assert!(rel_diff(&y, &yr) < 1e-4, "forward {what}");
    let g = (&y * &gy).unwrap().sum_all().unwrap().backward().unwrap();
    let dx = g.get(xv.as_tensor()).unwrap();
    let dx = match spec.input {
        Order::Nchw => dx.clone(),
        Order::Nhwc => dx.permute((0, 3, 1, 2)).unwrap(),
    };
    assert!(
        rel_diff(&dx, gr.get(xr.as_tensor()).unwrap()) < 1e-4,
        "dx {what}"
    );
    assert!(
        rel_diff(
            g.get(wv.as_tensor()).unwrap(),
            gr.get(wr.as_tensor()).unwrap()
        ) < 1e-4,
        "dw {what}"
    );
    assert!(
        rel_diff(
            g.get(bv.as_tensor()).unwrap(),
            gr.get(br.as_tensor()).unwrap()
        ) < 1e-4,
        "db {what}"
    );
}

#[test]
fn transpose_matches_candle_conv_transpose2d() {
    for isa in isas() {
        force_isa(Some(isa));
        // the mirrors of the encoder's layers at 3×64×64 and 3×37×53, batch 1 and 64
        for (h0, w0) in [(64, 64), (37, 53)] {
            for (l, (_, h, w)) in layer_shapes(3, h0, w0).into_iter().enumerate().skip(1) {
                let pad = mirror_padding(h, w);
                for n in [1, 64] {
                    let spec = Spec {
                        input: Order::Nhwc,
                        output: Order::Nhwc,
                        relu: true,
                    };
                    check_transpose(
                        l as u64 + 10 * n as u64,
                        n,
                        out_dim(h),
                        out_dim(w),
                        16,
                        pad,
                        spec,
                    );
                }
            }
            // the decoder's last layer: 16 → 3 channels, NCHW image out
            let pad = mirror_padding(h0, w0);
            check_transpose(
                5,
                4,
                out_dim(h0),
                out_dim(w0),
                3,
                pad,
                Spec {
                    input: Order::Nhwc,
                    ..Spec::default()
                },
            );
        }
        for pad in [(0, 0), (0, 1), (1, 0), (1, 1)] {
            for input in [Order::Nchw, Order::Nhwc] {
                for output in [Order::Nchw, Order::Nhwc] {
                    check_transpose(
                        3,
                        3,
                        2,
                        3,
                        16,
                        pad,
                        Spec {
                            input,
                            output,
                            relu: false,
                        },
                    );
                    check_transpose(
                        4,
                        2,
                        1,
                        1,
                        5,
                        pad,
                        Spec {
                            input,
                            output,
                            relu: true,
                        },
                    );
                }
            }
        }
    }
    force_isa(None);
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let mut rng = Pcg64Mcg::seed_from_u64(11);
    let x = rand_t(&mut rng, &[37, 3, 37, 41], 1.0);
    let params: Vec<(Var, Var)> = layer_shapes(3, 37, 41)
        .iter()
        .map(|&(ci, _, _)| {
            (
                Var::from_tensor(&rand_t(&mut rng, &[16, ci, 3, 3], 0.4)).unwrap(),
                Var::from_tensor(&rand_t(&mut rng, &[16], 0.1)).unwrap(),
            )
        })
        .collect();
    let run = |threads: usize| -> Vec<Vec<f32>> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let layers: Vec<(&Tensor, &Tensor)> = params
                .iter()
                .map(|(w, b)| (w.as_tensor(), b.as_tensor()))
                .collect();
            let y = conv_stack(&x, &layers).unwrap();
            let g = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
            let mut out = vec![y.flatten_all().unwrap().to_vec1::<f32>().unwrap()];
            for (w, b) in &params {
                out.push(
                    g.get(w.as_tensor())
                        .unwrap()
                        .flatten_all()
                        .unwrap()
                        .to_vec1::<f32>()
                        .unwrap(),
                );
                out.push(g.get(b.as_tensor()).unwrap().to_vec1::<f32>().unwrap());
            }
            out
        })
    };
    let one = run(1);
    assert_eq!(one, run(2));
    assert_eq!(one, run(3));
    // and the AVX2 path gives the same bits as AVX-512 (same FMA order per value)
    if detected_isa() == Isa::Avx512 {
        force_isa(Some(Isa::Avx2));
        let avx2 = run(2);
        force_isa(None);
        assert_eq!(one, avx2);
    }
}
