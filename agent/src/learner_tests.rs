//! Tests of the learner as a whole: exact undo, determinism, and that it learns.

use super::*;

/// A small image task: a bright column at `pos` on a dark 3×32×32 frame; the action moves
/// it; the reward is the closeness to the centre; the episode ends at the border.
struct ToyRoad {
    pos: f32,
    steps: u32,
}

const CHW: (usize, usize, usize) = (3, 32, 32);

impl ToyRoad {
    fn frame(&self) -> Vec<u8> {
        let (_, h, w) = CHW;
        let col = ((self.pos + 1.0) * 0.5 * (w - 1) as f32).round() as usize;
        let mut f = vec![20u8; h * w * 3];
        for y in 0..h {
            for x in col.saturating_sub(1)..(col + 2).min(w) {
                f[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&[250, 240, 200]);
            }
        }
        f
    }
}

fn image_spec() -> ObsSpec {
    ObsSpec {
        image: Some(CHW),
        scalars: 2,
        action_dim: 2,
    }
}

fn small_cfg() -> LearnerConfig {
    LearnerConfig {
        optimise_steps: 8,
        batch_size: 8,
        replay_capacity: 70,
        exploration_episodes: 1,
        noise_half_life: 3.0,
        ..LearnerConfig::default()
    }
}

fn all_options(cfg: LearnerConfig) -> LearnerConfig {
    LearnerConfig {
        layer_norm: true,
        augment_pad: 4,
        td3: true,
        policy_delay: 2,
        aux_recon_lr: 1e-3,
        ..cfg
    }
}

/// One training task: an episode of up to 30 steps with the noisy policy, then (unless
/// exploring) optimisation. Returns the episode's return.
fn train_task(l: &mut Learner, start: f32) -> f32 {
    let mut env = ToyRoad {
        pos: start,
        steps: 0,
    };
    l.begin_episode();
    let mut ret = 0.0;
    loop {
        let f0 = env.frame();
        let s0 = [env.pos, env.steps as f32 / 30.0];
        let o = Obs {
            image: Some(&f0),
            scalars: &s0,
        };
        let a = l.act(&o, true).unwrap();
        env.pos += 0.2 * a[0] + 0.05;
        env.steps += 1;
        let r = 1.0 - env.pos.abs();
        ret += r;
        let done = env.pos.abs() > 1.0;
        let f1 = env.frame();
        let s1 = [env.pos.clamp(-1.0, 1.0), env.steps as f32 / 30.0];
        l.remember(
            &o,
            &a,
            r,
            &Obs {
                image: Some(&f1),
                scalars: &s1,
            },
            done,
        )
        .unwrap();
        if done || env.steps == 30 {
            break;
        }
    }
    l.end_training_episode();
    if !l.exploring() {
        let rep = l.optimise(&mut |_| true).unwrap();
        assert_eq!(rep.steps, l.config().optimise_steps);
        assert!(rep.critic_loss.is_finite());
    }
    ret
}

/// Equality without printing megabytes of state on failure.
fn snapshots_equal(a: &LearnerSnapshot, b: &LearnerSnapshot) -> bool {
    a == b
}

#[test]
fn undo_then_redo_ends_bit_identical_to_doing_it_once() {
    for cfg in [small_cfg(), all_options(small_cfg())] {
        let mut l = Learner::new(&cfg, image_spec(), 11).unwrap();
        train_task(&mut l, 0.1);
        train_task(&mut l, -0.3);
        let before = l.snapshot().unwrap();
        assert!(!l.replay.is_full());
        // The buffer of 70 slots wraps during the next two tasks.
        train_task(&mut l, 0.5);
        train_task(&mut l, -0.6);
        assert!(l.replay.is_full());
        let once = l.snapshot().unwrap();
        let once_policy = l
            .policy(&Obs {
                image: Some(&ToyRoad { pos: 0.2, steps: 0 }.frame()),
                scalars: &[0.2, 0.0],
            })
            .unwrap();
        l.restore(&before).unwrap();
        assert!(
            snapshots_equal(&l.snapshot().unwrap(), &before),
            "restore is not exact"
        );
        train_task(&mut l, 0.5);
        train_task(&mut l, -0.6);
        let redo = l.snapshot().unwrap();
        assert!(
            snapshots_equal(&once, &redo),
            "redo differs (td3 {})",
            cfg.td3
        );
        let redo_policy = l
            .policy(&Obs {
                image: Some(&ToyRoad { pos: 0.2, steps: 0 }.frame()),
                scalars: &[0.2, 0.0],
            })
            .unwrap();
        assert_eq!(once_policy, redo_policy);
        // And the snapshot itself was not disturbed by the writes after it.
        l.restore(&before).unwrap();
        assert!(snapshots_equal(&l.snapshot().unwrap(), &before));
        assert!(before != once);
    }
}

#[test]
fn undo_goes_back_two_tasks_and_undoes_a_test_drive_too() {
    let cfg = small_cfg();
    let mut l = Learner::new(&cfg, image_spec(), 5).unwrap();
    train_task(&mut l, 0.0);
    let s0 = l.snapshot().unwrap();
    train_task(&mut l, 0.3);
    let s1 = l.snapshot().unwrap();
    train_task(&mut l, -0.3);
    l.restore(&s1).unwrap();
    l.restore(&s0).unwrap();
    assert!(l.snapshot().unwrap() == s0);
    assert_eq!(l.train_episodes(), 1);
}

#[test]
fn same_seed_same_bits_other_seed_other_bits() {
    let run = |seed| {
        let mut l = Learner::new(&all_options(small_cfg()), image_spec(), seed).unwrap();
        for k in 0..3 {
            train_task(&mut l, 0.2 * k as f32 - 0.2);
        }
        l.snapshot().unwrap()
    };
    let a = run(3);
    assert!(a == run(3), "same seed, different state");
    assert!(a != run(4), "different seeds, same state");
}

#[test]
fn snapshots_are_cheap_while_the_buffer_is_shared() {
    let cfg = LearnerConfig {
        replay_capacity: 2000,
        ..small_cfg()
    };
    let mut l = Learner::new(&cfg, image_spec(), 2).unwrap();
    for k in 0..6 {
        train_task(&mut l, 0.1 * k as f32);
    }
    let snap = l.snapshot().unwrap();
    let m = snap.memory();
    let frame = 3 * 32 * 32;
    assert!(m.replay.reachable >= l.replay_len() * frame, "{m:?}");
    // Nothing is copied until the live buffer writes.
    assert_eq!(m.replay.exclusive, 0, "{m:?}");
    assert!(m.replay.fixed < 2048, "{m:?}");
    assert_eq!(m.networks, 4 * 4 * l.parameter_count(), "{m:?}");
    train_task(&mut l, 0.0);
    let m = snap.memory();
    // Now the snapshot alone holds the chunks written since: some, not the whole buffer.
    assert!(
        m.replay.exclusive > 0 && m.replay.exclusive < m.replay.reachable,
        "{m:?}"
    );
}

#[test]
fn a_vehicle_image_fits_the_spec_made_from_it() {
    let mut img = Image::new(40, 33);
    img.data[3 * (10 * 40 + 7)] = 255;
    let spec = ObsSpec::for_image(&img, 2, 2);
    assert_eq!(spec.image, Some((3, 33, 40)));
    let mut l = Learner::new(&small_cfg(), spec, 0).unwrap();
    let a = l.act(&Obs::with_image(&img, &[0.1, 0.0]), false).unwrap();
    assert!(a.len() == 2 && a.iter().all(|x| x.abs() <= 1.0));
}

#[test]
fn the_learner_can_move_to_the_agent_thread() {
    fn send<T: Send + 'static>() {}
    send::<Learner>();
    send::<LearnerSnapshot>();
}

#[test]
fn exploration_episodes_and_the_half_life() {
    let cfg = LearnerConfig {
        exploration_episodes: 2,
        noise_half_life: 4.0,
        ..small_cfg()
    };
    let mut l = Learner::new(&cfg, image_spec(), 0).unwrap();
    assert!(l.exploring() && l.noise_scale() == 1.0);
    l.end_training_episode();
    assert!(l.exploring());
    l.end_training_episode();
    assert!(!l.exploring());
    l.end_training_episode();
    l.end_training_episode();
    assert!((l.noise_scale() - 0.5).abs() < 1e-7);
    // Test episodes act without noise: the same action every time.
    let f = ToyRoad { pos: 0.0, steps: 0 }.frame();
    let o = Obs {
        image: Some(&f),
        scalars: &[0.0, 0.0],
    };
    let a = l.act(&o, false).unwrap();
    assert_eq!(a, l.act(&o, false).unwrap());
    assert_eq!(a, l.policy(&o).unwrap());
    assert_ne!(a, l.act(&o, true).unwrap());
}

#[test]
fn wrong_observations_are_refused_with_a_reason() {
    let mut l = Learner::new(&small_cfg(), image_spec(), 0).unwrap();
    let e = l
        .act(
            &Obs {
                image: Some(&[0u8; 10]),
                scalars: &[0.0, 0.0],
            },
            true,
        )
        .unwrap_err();
    assert!(e.to_string().contains("3×32×32"), "{e}");
    let f = ToyRoad { pos: 0.0, steps: 0 }.frame();
    let e = l
        .act(
            &Obs {
                image: Some(&f),
                scalars: &[0.0],
            },
            true,
        )
        .unwrap_err();
    assert!(e.to_string().contains("scalars"), "{e}");
    let tiny = ObsSpec {
        image: Some((3, 16, 16)),
        scalars: 2,
        action_dim: 2,
    };
    assert!(Learner::new(&small_cfg(), tiny, 0).is_err());
}

#[test]
fn weights_round_trip_through_safetensors() {
    let dir = std::env::temp_dir().join(format!("l2d-learner-weights-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    let mut a = Learner::new(&small_cfg(), image_spec(), 1).unwrap();
    train_task(&mut a, 0.0);
    train_task(&mut a, 0.2);
    a.save_weights(&path).unwrap();
    let mut b = Learner::new(&small_cfg(), image_spec(), 2).unwrap();
    let f = ToyRoad { pos: 0.4, steps: 0 }.frame();
    let o = Obs {
        image: Some(&f),
        scalars: &[0.4, 0.0],
    };
    assert_ne!(a.policy(&o).unwrap(), b.policy(&o).unwrap());
    b.load_weights(&path).unwrap();
    assert_eq!(a.policy(&o).unwrap(), b.policy(&o).unwrap());
    let sa = a.snapshot().unwrap();
    let sb = b.snapshot().unwrap();
    assert!(sa.online == sb.online && sa.targets == sb.targets);
    let other = Learner::new(
        &LearnerConfig {
            hidden: 9,
            ..small_cfg()
        },
        image_spec(),
        0,
    );
    let e = other.unwrap().load_weights(&path).unwrap_err();
    assert!(format!("{e:#}").contains("model.safetensors"), "{e:#}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn config_reads_partial_json_and_refuses_unknown_fields() {
    let c: LearnerConfig = serde_json::from_str(r#"{"gamma": 0.99, "td3": true}"#).unwrap();
    assert_eq!(
        (c.gamma, c.td3, c.batch_size, c.grad_clip),
        (0.99, true, 64, Some(0.005))
    );
    assert!(serde_json::from_str::<LearnerConfig>(r#"{"gama": 0.99}"#).is_err());
    let d = LearnerConfig::default();
    let back: LearnerConfig = serde_json::from_str(&serde_json::to_string(&d).unwrap()).unwrap();
    assert_eq!(back, d);
}

/// A one-step task on vector observations: reward −(a − target(s))², always terminal. The
/// actor must learn to output the target: this catches a wrong sign or a broken gradient
/// path from the critic to the actor.
#[test]
fn the_actor_learns_a_one_step_task() {
    let cfg = LearnerConfig {
        optimise_steps: 2000,
        batch_size: 64,
        actor_lr: 3e-3,
        critic_lr: 3e-3,
        grad_clip: None,
        mlp_encoder: vec![32],
        hidden: 32,
        exploration: ExplorationPolicy::Uniform,
        // The penalty pulls the action towards 0, off the target this test checks; plain
        // DDPG (one critic) is the gradient path under test.
        actor_pre_tanh_l2: 0.0,
        td3: false,
        ..LearnerConfig::default()
    };
    let spec = ObsSpec {
        image: None,
        scalars: 1,
        action_dim: 1,
    };
    let mut l = Learner::new(&cfg, spec, 7).unwrap();
    let target = |s: f32| 0.6 * s;
    let mut rng = stream(99, 0);
    for _ in 0..300 {
        let s = [rng.random_range(-1.0f32..=1.0)];
        let a = l
            .act(
                &Obs {
                    image: None,
                    scalars: &s,
                },
                true,
            )
            .unwrap();
        let r = -(a[0] - target(s[0])).powi(2);
        l.remember(
            &Obs {
                image: None,
                scalars: &s,
            },
            &a,
            r,
            &Obs {
                image: None,
                scalars: &s,
            },
            true,
        )
        .unwrap();
    }
    l.end_training_episode();
    l.optimise(&mut |_| true).unwrap();
    for s in [-0.8f32, -0.3, 0.0, 0.5, 0.9] {
        let a = l
            .policy(&Obs {
                image: None,
                scalars: &[s],
            })
            .unwrap()[0];
        assert!(
            (a - target(s)).abs() < 0.15,
            "s {s}: action {a}, target {}",
            target(s)
        );
    }
}

/// The same from pixels: the best action is ±0.5 by the bright column's side. Checks that
/// the critic trains the conv encoder and the actor reads its features. Heavy with candle's
/// own conv2d (about 10 s): `cargo test -p l2d-agent --lib -- --ignored from_pixels`.
#[test]
#[ignore]
fn the_actor_learns_a_one_step_task_from_pixels() {
    let cfg = LearnerConfig {
        optimise_steps: 600,
        batch_size: 16,
        actor_lr: 3e-3,
        critic_lr: 3e-3,
        grad_clip: None,
        hidden: 16,
        exploration: ExplorationPolicy::Uniform,
        actor_pre_tanh_l2: 0.0,
        ..LearnerConfig::default()
    };
    let spec = ObsSpec {
        image: Some(CHW),
        scalars: 0,
        action_dim: 1,
    };
    let mut l = Learner::new(&cfg, spec, 3).unwrap();
    let mut rng = stream(98, 0);
    for _ in 0..300 {
        let pos = rng.random_range(-0.9f32..=0.9);
        let f = ToyRoad { pos, steps: 0 }.frame();
        let o = Obs {
            image: Some(&f),
            scalars: &[],
        };
        let a = l.act(&o, true).unwrap();
        let r = -(a[0] - pos.signum() * 0.5).powi(2);
        l.remember(&o, &a, r, &o, true).unwrap();
    }
    l.end_training_episode();
    l.optimise(&mut |_| true).unwrap();
    for pos in [-0.8f32, -0.5, 0.5, 0.8] {
        let f = ToyRoad { pos, steps: 0 }.frame();
        let a = l
            .policy(&Obs {
                image: Some(&f),
                scalars: &[],
            })
            .unwrap()[0];
        assert!(a * pos.signum() > 0.2, "column at {pos}: action {a}");
    }
}

/// Resume's path: a snapshot serialised, read back into a fresh learner of the same
/// configuration, continues exactly as the original does.
#[test]
fn a_serialised_snapshot_restored_into_a_new_learner_continues_identically() {
    let cfg = all_options(small_cfg());
    let mut a = Learner::new(&cfg, image_spec(), 21).unwrap();
    train_task(&mut a, 0.0);
    train_task(&mut a, 0.4);
    let json = serde_json::to_string(&a.snapshot().unwrap()).unwrap();
    let back: LearnerSnapshot = serde_json::from_str(&json).unwrap();
    let orig = a.snapshot().unwrap();
    assert!(back.online == orig.online, "online");
    assert!(back.targets == orig.targets, "targets");
    assert!(back.critic_opt == orig.critic_opt, "copt");
    assert!(back.actor_opt == orig.actor_opt, "aopt");
    assert!(back.replay == orig.replay, "replay");
    assert!(back.noise == orig.noise, "noise");
    assert!(back.rng_noise == orig.rng_noise, "rng");
    assert!(back == orig);
    let mut b = Learner::new(&cfg, image_spec(), 999).unwrap();
    b.restore(&back).unwrap();
    train_task(&mut a, -0.2);
    train_task(&mut b, -0.2);
    assert!(a.snapshot().unwrap() == b.snapshot().unwrap());
    // A learner of another shape refuses it.
    let mut c = Learner::new(&LearnerConfig { hidden: 4, ..cfg }, image_spec(), 0).unwrap();
    assert!(c.restore(&back).is_err());
}

/// The shifts are vertical only unless `augment_horizontal`: ToyRoad's frames are vertical
/// bars, which a vertical shift leaves unchanged and a horizontal one moves.
#[test]
fn image_shifts_are_vertical_unless_horizontal_is_asked_for() {
    for horizontal in [false, true] {
        let cfg = LearnerConfig {
            augment_pad: 4,
            augment_horizontal: horizontal,
            augment_brightness: 0.0,
            ..small_cfg()
        };
        let mut l = Learner::new(&cfg, image_spec(), 3).unwrap();
        train_task(&mut l, 0.0);
        let b = l.make_batch().unwrap();
        let img = b.img.unwrap();
        let unshifted: Vec<Vec<u8>> = b
            .slots
            .iter()
            .map(|&s| l.replay.frame(s).to_vec())
            .collect();
        let refs: Vec<&[u8]> = unshifted.iter().map(|f| &f[..]).collect();
        let plain = batch::images(&refs, CHW, 0, &[]).unwrap();
        let moved = (img - plain)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        if horizontal {
            assert!(moved > 0.5, "horizontal shifts should move the bars");
        } else {
            assert_eq!(moved, 0.0, "vertical shifts must leave vertical bars alone");
        }
    }
}

/// Brightness jitter scales every image of a batch by its own factor in [1 − b, 1 + b],
/// observation and next observation apart; with 0 the batch holds the frames as stored.
#[test]
fn brightness_jitter_scales_each_image_by_its_own_factor() {
    for b in [0.0f32, 0.2] {
        let cfg = LearnerConfig {
            augment_pad: 0,
            augment_brightness: b,
            ..small_cfg()
        };
        let mut l = Learner::new(&cfg, image_spec(), 3).unwrap();
        train_task(&mut l, 0.0);
        let batch = l.make_batch().unwrap();
        let stored = |slots: &[usize]| {
            let frames: Vec<&[u8]> = slots.iter().map(|&s| l.replay.frame(s)).collect();
            batch::images(&frames, CHW, 0, &[]).unwrap()
        };
        let next: Vec<usize> = batch.slots.iter().map(|&s| l.replay.next_slot(s)).collect();
        let mut factors = vec![];
        for (img, plain) in [
            (batch.img.as_ref().unwrap(), stored(&batch.slots)),
            (batch.next_img.as_ref().unwrap(), stored(&next)),
        ] {
            let img = img.flatten_from(1).unwrap().to_vec2::<f32>().unwrap();
            let plain = plain.flatten_from(1).unwrap().to_vec2::<f32>().unwrap();
            for (x, p) in img.iter().zip(&plain) {
                // ToyRoad's frames are dark (20) with a bright bar (up to 250): the ratio
                // at the brightest value is the factor, and every value has it.
                let (i, &pmax) = p
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.total_cmp(b.1))
                    .unwrap();
                let k = x[i] / pmax;
                assert!((1.0 - b - 1e-6..=1.0 + b + 1e-6).contains(&k), "factor {k}");
                for (xv, pv) in x.iter().zip(p) {
                    assert!((xv - k * pv).abs() < 1e-6, "{xv} is not {k} × {pv}");
                }
                factors.push(k);
            }
        }
        let spread = factors.iter().copied().fold(f32::MIN, f32::max)
            - factors.iter().copied().fold(f32::MAX, f32::min);
        if b == 0.0 {
            assert_eq!(spread, 0.0, "no jitter: every factor 1");
        } else {
            assert!(
                spread > 0.1,
                "jitter should vary the factors, spread {spread}"
            );
        }
    }
}

/// The auxiliary decoder learns to reconstruct the frames, moves the encoder, is saved with
/// the weights, and a snapshot with it does not fit a learner without it.
#[test]
fn the_auxiliary_decoder_learns_to_reconstruct_and_travels_with_the_weights() {
    let cfg = LearnerConfig {
        optimise_steps: 60,
        aux_recon_lr: 3e-3,
        ..small_cfg()
    };
    let mut l = Learner::new(&cfg, image_spec(), 7).unwrap();
    let enc0 = l.enc.values().unwrap();
    train_task(&mut l, 0.0);
    train_task(&mut l, 0.3);
    let mut losses = vec![];
    for _ in 0..3 {
        l.optimise(&mut |st| {
            losses.push(st.recon_loss.unwrap());
            true
        })
        .unwrap();
    }
    let (first, last) = (losses[0], losses[losses.len() - 1]);
    assert!(last < 0.5 * first, "recon loss {first} -> {last}");
    assert_ne!(l.enc.values().unwrap(), enc0);
    let plain = Learner::new(&small_cfg(), image_spec(), 7).unwrap();
    assert!(l.parameter_count() > plain.parameter_count());

    let dir = std::env::temp_dir().join(format!("l2d-learner-aux-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    l.save_weights(&path).unwrap();
    let mut b = Learner::new(&cfg, image_spec(), 8).unwrap();
    b.load_weights(&path).unwrap();
    let (sa, sb) = (l.snapshot().unwrap(), b.snapshot().unwrap());
    assert!(sa.aux.as_ref().unwrap().decoder == sb.aux.as_ref().unwrap().decoder);
    std::fs::remove_dir_all(&dir).ok();

    let mut other = Learner::new(&small_cfg(), image_spec(), 7).unwrap();
    let e = other.restore(&sa).unwrap_err();
    assert!(format!("{e:#}").contains("aux_recon_lr"), "{e:#}");
}

/// With `grey_world` every image the networks see carries its frame's grey-world gains:
/// the optimiser's batches, bit for bit, and the policy, which therefore acts the same on a
/// frame and on the frame under a dimmer, tinted light. Without it the light changes the
/// action.
#[test]
fn grey_world_removes_the_light_from_batches_and_actions() {
    let frame = ToyRoad { pos: 0.3, steps: 0 }.frame();
    // light [0.5, 0.75, 0.25] keeps every byte exact (20, 250, 240 and 200 times it)
    let light = [0.5f32, 0.75, 0.25];
    let lit: Vec<u8> = frame
        .iter()
        .enumerate()
        .map(|(i, &v)| (f32::from(v) * light[i % 3]) as u8)
        .collect();
    let mut change = vec![];
    for on in [false, true] {
        let cfg = LearnerConfig {
            augment_pad: 0,
            augment_brightness: 0.0,
            grey_world: on,
            ..small_cfg()
        };
        let mut l = Learner::new(&cfg, image_spec(), 3).unwrap();
        train_task(&mut l, 0.0);
        let b = l.make_batch().unwrap();
        let frames: Vec<&[u8]> = b.slots.iter().map(|&s| l.replay.frame(s)).collect();
        let views: Vec<batch::View> = frames
            .iter()
            .map(|f| {
                let g = if on { batch::grey_world(f) } else { [1.0; 3] };
                batch::View::plain(0).with_channel_gain(g)
            })
            .collect();
        let want = batch::images(&frames, CHW, 0, &views).unwrap();
        let bits = |t: &Tensor| {
            let v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            v.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
        };
        assert_eq!(
            bits(b.img.as_ref().unwrap()),
            bits(&want),
            "grey_world {on}"
        );
        let act = |f: &[u8]| {
            l.policy(&Obs {
                image: Some(f),
                scalars: &[0.5, 0.0],
            })
            .unwrap()
        };
        let (a, b) = (act(&frame), act(&lit));
        change.push(
            a.iter()
                .zip(&b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max),
        );
    }
    assert!(
        change[0] > 1e-4,
        "without grey_world the light changes the action"
    );
    assert!(
        change[1] < 1e-3 * change[0],
        "with it: {} vs {}",
        change[1],
        change[0]
    );
}

#[test]
fn grey_world_needs_rgb_images() {
    let cfg = LearnerConfig {
        grey_world: true,
        ..small_cfg()
    };
    let spec = ObsSpec {
        image: Some((1, 32, 32)),
        ..image_spec()
    };
    let Err(e) = Learner::new(&cfg, spec, 0) else {
        panic!("a grey-scale image with grey_world must be refused")
    };
    assert!(format!("{e:#}").contains("grey_world needs RGB"), "{e:#}");
    // vector observations ignore it
    let vec_spec = ObsSpec {
        image: None,
        scalars: 3,
        action_dim: 1,
    };
    assert!(Learner::new(&cfg, vec_spec, 0).is_ok());
}

#[test]
fn an_ensemble_keeps_one_copy_of_the_frames_and_ends_as_separate_learners_would() {
    let cfg = small_cfg();
    let make = || -> Vec<Learner> {
        [7, 8, 9]
            .map(|s| Learner::new(&cfg, image_spec(), s).unwrap())
            .into()
    };
    let (mut alone, mut group) = (make(), make());
    // Scripted episodes (the same transitions for both sets), long enough that the ring of
    // 70 slots wraps; optimisation after every episode but the first (exploration).
    let episode = |alone: &mut [Learner], group: &mut [Learner], ep: u32| {
        alone
            .iter_mut()
            .chain(group.iter_mut())
            .for_each(Learner::begin_episode);
        let mut env = ToyRoad {
            pos: 0.1 * ep as f32 - 0.2,
            steps: 0,
        };
        loop {
            let (f0, s0) = (env.frame(), [env.pos, env.steps as f32 / 30.0]);
            let a = [((env.steps + ep) as f32 * 0.7).sin() * 0.5, 0.1];
            env.pos += 0.1 * a[0] + 0.03;
            env.steps += 1;
            let done = env.pos.abs() > 1.0;
            let (f1, s1) = (
                env.frame(),
                [env.pos.clamp(-1.0, 1.0), env.steps as f32 / 30.0],
            );
            let o = Obs {
                image: Some(&f0),
                scalars: &s0,
            };
            let n = Obs {
                image: Some(&f1),
                scalars: &s1,
            };
            let r = 1.0 - env.pos.abs();
            for m in alone.iter_mut() {
                m.remember(&o, &a, r, &n, done).unwrap();
            }
            Learner::remember_group(group, &o, &a, r, &n, done).unwrap();
            if done || env.steps == 25 {
                break;
            }
        }
        for m in alone.iter_mut().chain(group.iter_mut()) {
            m.end_training_episode();
            if !m.exploring() {
                m.optimise(&mut |_| true).unwrap();
            }
        }
    };
    for ep in 0..3 {
        episode(&mut alone, &mut group, ep);
    }
    let before: Vec<_> = group.iter().map(|m| m.snapshot().unwrap()).collect();
    for ep in 3..5 {
        episode(&mut alone, &mut group, ep);
    }
    assert!(group[0].replay.is_full());
    for (i, (a, g)) in alone.iter().zip(&group).enumerate() {
        assert!(
            snapshots_equal(&a.snapshot().unwrap(), &g.snapshot().unwrap()),
            "member {i}"
        );
        assert!(g.shares_replay_data_with(&group[0]), "member {i}");
    }
    assert!(!alone[1].shares_replay_data_with(&alone[0]));
    // Undo: the restored members share their data again and continue as before.
    for (g, s) in group.iter_mut().zip(&before) {
        g.restore(s).unwrap();
    }
    assert!(group[2].shares_replay_data_with(&group[0]));
    let mut alone2 = make();
    for (a, s) in alone2.iter_mut().zip(&before) {
        a.restore(s).unwrap();
    }
    for ep in 3..5 {
        episode(&mut alone2, &mut group, ep);
    }
    for (a, g) in alone.iter().zip(&group) {
        assert!(snapshots_equal(
            &a.snapshot().unwrap(),
            &g.snapshot().unwrap()
        ));
    }
}
