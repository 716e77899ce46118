//! `l2d eval`: the paper's Table I on the simulator. For each seed it runs the random and the
//! zero policy over the test route, and trains DDPG from pixels and from the VAE until a test
//! drive completes the route with no disengagement (or an episode cap), testing after every
//! `test_every` training episodes once the exploration episodes are over. Every run goes
//! through the same in-process machinery as `l2d run` ([`crate::headless`]), in its own run
//! folder `DIR/s<seed>-<model>/`, and leaves `eval.json` there when it is done, so an
//! interrupted evaluation started again with the same `--out` skips what is finished. Then
//! `DIR/table.json`, `DIR/table.md` and `DIR/curves.png` (see [`table`] and [`plot`]).

pub mod plot;
pub mod table;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use l2d_agent::messages::{Command, EpisodeTask, Event, Task};
use l2d_agent::policy::PolicyKind;
use l2d_agent::runfolder::write_atomic;
use l2d_agent::summary::EpisodeRecord;
use l2d_agent::summary::Summary;
use l2d_agent::workflow::AgentHandle;
use l2d_agent::workflow::StateKind;
use serde::{Deserialize, Serialize};

use crate::config::Config;
use table::{EvalTable, Model, Row, SeedResult, TestDrive, meters_per_disengagement};

/// The `eval` section: how `l2d eval` trains its learners.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// A learner's run stops after this many training episodes even if no test drive was
    /// clean (it is then tested once more and counted as not solved).
    pub max_train_episodes: u32,
    /// Test after every this many training episodes (after the exploration episodes).
    pub test_every: u32,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            max_train_episodes: 40,
            test_every: 1,
        }
    }
}

/// `l2d eval`
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// How many seeds: `--first-seed`, `--first-seed + 1`, ...
    #[arg(long, default_value_t = 3)]
    pub seeds: u32,
    /// The first seed.
    #[arg(long, default_value_t = 1)]
    pub first_seed: u64,
    /// The output folder: one run folder per seed and model, the table and the plot.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Which rows, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "random,zero,pixels,vae"
    )]
    pub models: Vec<Model>,
    /// Training episode cap of a learner's run [eval.max_train_episodes].
    #[arg(long, value_name = "N")]
    pub max_episodes: Option<u32>,
    /// Test after every this many training episodes [eval.test_every].
    #[arg(long, value_name = "K")]
    pub test_every: Option<u32>,
}

/// The config of one run of the evaluation.
pub fn run_config(base: &Config, model: Model, seed: u64) -> Config {
    let mut cfg = base.clone();
    cfg.seed = seed;
    (cfg.agent.policy, cfg.agent.state) = match model {
        Model::Random => (PolicyKind::Random, base.agent.state),
        Model::Zero => (PolicyKind::Zero, base.agent.state),
        Model::Pixels => (PolicyKind::Learned, StateKind::Pixels),
        Model::Vae => (PolicyKind::Learned, StateKind::Vae),
    };
    cfg
}

/// What the train-until-clean loop decides when the agent is idle.
#[derive(Debug)]
pub struct Schedule {
    cap: u64,
    test_every: u64,
    /// Training episodes done.
    trained: u64,
    last_was_test: bool,
    /// The test drive running, if any.
    current: Option<TestDrive>,
    /// Finished test drives.
    pub tests: Vec<TestDrive>,
}

impl Schedule {
    /// A loop with an episode cap, testing every `test_every` training episodes.
    pub fn new(cap: u32, test_every: u32) -> Self {
        Self {
            cap: u64::from(cap),
            test_every: u64::from(test_every.max(1)),
            trained: 0,
            last_was_test: false,
            current: None,
            tests: vec![],
        }
    }

    /// Whether the latest test drive was clean.
    pub fn solved(&self) -> bool {
        self.tests.last().is_some_and(|t| t.clean)
    }

    /// A test episode (one segment of the drive) ended.
    pub fn test_episode(&mut self, r: &EpisodeRecord) {
        let t = self.current.get_or_insert(TestDrive {
            train_episodes: self.trained,
            first_disengagement_m: r.distance_m,
            distance_m: 0.0,
            disengagements: 0,
            clean: false,
        });
        t.distance_m += r.distance_m;
        t.disengagements += u32::from(r.disengagement);
        t.clean = t.disengagements == 0 && r.end == "route_complete";
    }

    /// The agent is idle after `trained` training episodes and says whether the next
    /// training episode is still pure exploration: the next task, `None` to finish. A test
    /// drive that just ended is filed first (returned as `Some` in the second field).
    pub fn next(&mut self, trained: u64, exploring: bool) -> (Option<Task>, Option<TestDrive>) {
        let finished = self.current.take();
        if let Some(t) = &finished {
            self.tests.push(t.clone());
        }
        self.trained = trained;
        if self.solved() {
            return (None, finished);
        }
        let due = !self.last_was_test
            && trained > 0
            && !exploring
            && (trained.is_multiple_of(self.test_every) || trained >= self.cap);
        let task = if due {
            self.last_was_test = true;
            Some(Task::Test)
        } else if trained >= self.cap {
            None
        } else {
            self.last_was_test = false;
            Some(Task::Train)
        };
        (task, finished)
    }
}

/// How a headless run ended.
struct Driven {
    /// The run's summary.
    pub summary: Summary,
    /// Whether the agent reported an error (a task failed and was rolled back).
    pub failed: bool,
}

/// Drive a started run without a console until it finishes: every event goes to `on_event`,
/// which answers each [`Event::Idle`] with the next task (`None`: done) and ignores the
/// rest. Errors and refusals are printed to stderr.
fn drive(handle: AgentHandle, mut on_event: impl FnMut(&Event) -> Option<Task>) -> Result<Driven> {
    let mut failed = false;
    for event in handle.events.iter() {
        let next = on_event(&event);
        match event {
            Event::Idle(_) => {
                handle
                    .commands
                    .send(Command::Run(next.unwrap_or(Task::Done)))
                    .ok();
            }
            Event::Refused(why) => eprintln!("refused: {why}"),
            Event::Error(e) => {
                eprintln!("error: {e}");
                failed = true;
            }
            _ => {}
        }
    }
    let summary = l2d_agent::workflow::join(handle.thread)?;
    Ok(Driven { summary, failed })
}

/// The file a finished run leaves in its folder.
const RESULT_FILE: &str = "eval.json";

fn progress(model: Model, seed: u64, t: &TestDrive) -> String {
    format!(
        "  {:<6} seed {seed}: after {:>2} training episodes: test {:>5.1} m before the first disengagement, {:>5.1} m with {} disengagement{}{}",
        model.name(),
        t.train_episodes,
        t.first_disengagement_m,
        t.distance_m,
        t.disengagements,
        if t.disengagements == 1 { "" } else { "s" },
        if t.clean { ": clean" } else { "" }
    )
}

/// Run one model on one seed in `dir` (which must not hold a run) and return its result.
pub fn run_one(
    cfg: &Config,
    model: Model,
    seed: u64,
    dir: &Path,
    ecfg: &EvalConfig,
) -> Result<SeedResult> {
    let started = Instant::now();
    let handle = crate::headless::start_in(cfg, dir)?;
    let mut schedule = Schedule::new(ecfg.max_train_episodes, ecfg.test_every);
    let mut baseline_done = false;
    let driven = drive(handle, |event| match event {
        Event::Idle(status) if model.learns() => {
            let (task, finished) = schedule.next(status.train_episodes, status.exploring);
            if let Some(t) = finished {
                eprintln!("{}", progress(model, seed, &t));
            }
            task
        }
        Event::Idle(_) => {
            let first = !baseline_done;
            baseline_done = true;
            first.then_some(Task::Test)
        }
        Event::EpisodeEnded(r) if r.task == EpisodeTask::Test && model.learns() => {
            schedule.test_episode(r);
            None
        }
        _ => None,
    })?;
    if driven.failed {
        bail!(
            "{} seed {seed}: a task failed (see {})",
            model.name(),
            dir.display()
        );
    }
    let table = &driven.summary.table;
    let test_distance_m = f64::from(table.test.distance_m);
    let test_disengagements = table.test.disengagements;
    let learner = model.learns();
    Ok(SeedResult {
        seed,
        run_dir: dir.display().to_string(),
        train_episodes: learner.then_some(table.train.episodes),
        train_distance_m: learner.then_some(f64::from(table.train.distance_m)),
        train_time_s: learner.then_some(f64::from(table.train.time_s)),
        test_distance_m,
        test_disengagements,
        test_meters_per_disengagement: meters_per_disengagement(
            test_distance_m,
            f64::from(test_disengagements),
        ),
        solved: learner.then(|| schedule.solved()),
        tests: schedule.tests,
        wall_time_s: started.elapsed().as_secs_f64(),
    })
}

/// The curves of the learners: one series per learner and seed.
fn curves(rows: &[Row]) -> Vec<plot::Series> {
    let mut out = vec![];
    for r in rows.iter().filter(|r| r.model.learns()) {
        for (i, p) in r.per_seed.iter().enumerate() {
            let shade = (i as f32 * 0.25).min(0.6);
            let base: [f32; 3] = match r.model {
                Model::Pixels => [31.0, 90.0, 200.0],
                _ => [230.0, 110.0, 10.0],
            };
            let rgb = base.map(|c| (c + (255.0 - c) * shade) as u8);
            out.push(plot::Series {
                label: format!("{} seed {}", r.model.name(), p.seed),
                rgb,
                points: p
                    .tests
                    .iter()
                    .map(|t| (t.train_episodes as f64, f64::from(t.first_disengagement_m)))
                    .collect(),
            });
        }
    }
    out
}

/// Run `l2d eval`.
pub fn run(args: &EvalArgs, base: &Config) -> Result<()> {
    if args.seeds == 0 {
        return Err(crate::usage("--seeds must be at least 1"));
    }
    if args.models.is_empty() {
        return Err(crate::usage("--models names no model"));
    }
    let mut ecfg = base.eval.clone();
    if let Some(n) = args.max_episodes {
        ecfg.max_train_episodes = n;
    }
    if let Some(k) = args.test_every {
        ecfg.test_every = k;
    }
    if ecfg.max_train_episodes == 0 || ecfg.test_every == 0 {
        return Err(crate::usage(
            "the episode cap and the test interval must be at least 1",
        ));
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let seeds: Vec<u64> = (0..u64::from(args.seeds))
        .map(|i| args.first_seed + i)
        .collect();
    let mut models = args.models.clone();
    models.dedup();
    let total = seeds.len() * models.len();
    let started = Instant::now();
    let mut results: Vec<(Model, SeedResult)> = vec![];
    let mut k = 0;
    for &seed in &seeds {
        for &model in &models {
            k += 1;
            let dir = args.out.join(format!("s{seed}-{}", model.name()));
            let done = dir.join(RESULT_FILE);
            let r = if done.exists() {
                let text = std::fs::read_to_string(&done)
                    .with_context(|| format!("cannot read {}", done.display()))?;
                let r: SeedResult = serde_json::from_str(&text)
                    .with_context(|| format!("{} is damaged", done.display()))?;
                eprintln!(
                    "[{k}/{total}] {} seed {seed}: done before, read {}",
                    model.name(),
                    done.display()
                );
                r
            } else {
                if dir.exists() {
                    bail!(
                        "{} holds an unfinished run (no {RESULT_FILE}): remove it to run it again",
                        dir.display()
                    );
                }
                eprintln!(
                    "[{k}/{total}] {} seed {seed}: running in {}",
                    model.name(),
                    dir.display()
                );
                let cfg = run_config(base, model, seed);
                let r = run_one(&cfg, model, seed, &dir, &ecfg)?;
                write_atomic(&done, (serde_json::to_string_pretty(&r)? + "\n").as_bytes())?;
                r
            };
            eprintln!("[{k}/{total}] {}", result_line(model, &r));
            results.push((model, r));
        }
    }
    let rows: Vec<Row> = models
        .iter()
        .map(|&m| {
            Row::new(
                m,
                results
                    .iter()
                    .filter(|(mm, _)| *mm == m)
                    .map(|(_, r)| r.clone())
                    .collect(),
            )
        })
        .collect();
    let table = EvalTable {
        seeds,
        route_length_m: base.sim.test_route_length_m,
        max_train_episodes: ecfg.max_train_episodes,
        test_every: ecfg.test_every,
        wall_time_s: results.iter().map(|(_, r)| r.wall_time_s).sum(),
        rows,
    };
    write_outputs(&table, &args.out)?;
    print!("{}", table.markdown());
    for line in table.comparisons() {
        eprintln!("l2d eval: {line}");
    }
    eprintln!(
        "l2d eval: {total} runs ({:.0} s in this invocation, {:.0} s of runs in all); wrote {}, {}, {}",
        started.elapsed().as_secs_f64(),
        table.wall_time_s,
        args.out.join("table.json").display(),
        args.out.join("table.md").display(),
        args.out.join("curves.png").display()
    );
    Ok(())
}

/// Write `table.json`, `table.md` and, with a learner in the table, `curves.png`.
pub fn write_outputs(table: &EvalTable, out: &Path) -> Result<()> {
    write_atomic(
        &out.join("table.json"),
        (serde_json::to_string_pretty(table)? + "\n").as_bytes(),
    )?;
    write_atomic(&out.join("table.md"), table.markdown().as_bytes())?;
    let series = curves(&table.rows);
    if !series.is_empty() {
        let img = plot::draw(
            &series,
            f64::from(table.route_length_m),
            "test distance before the first disengagement (m)",
            "training episodes",
        );
        img.save_png(out.join("curves.png"))?;
    }
    Ok(())
}

fn result_line(model: Model, r: &SeedResult) -> String {
    let train = match (r.train_episodes, r.train_distance_m, r.train_time_s) {
        (Some(e), Some(d), Some(t)) => format!(
            "trained {e} episodes, {d:.1} m, {}{}; ",
            table::minutes(Some(t)),
            if r.solved == Some(true) {
                ""
            } else {
                " (cap reached, not solved)"
            }
        ),
        _ => String::new(),
    };
    format!(
        "{} seed {}: {train}test {:.1} m, {} disengagements, {} m per disengagement ({:.0} s)",
        model.name(),
        r.seed,
        r.test_distance_m,
        r.test_disengagements,
        r.test_meters_per_disengagement
            .map_or("-".into(), |m| format!("{m:.1}")),
        r.wall_time_s
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(distance_m: f32, end: &str) -> EpisodeRecord {
        EpisodeRecord {
            task: EpisodeTask::Test,
            index: 0,
            segment: 0,
            start_m: 0.0,
            distance_m,
            duration_s: 1.0,
            steps: 1,
            end: end.into(),
            disengagement: end.starts_with("disengaged"),
            noise_scale: 0.0,
            exploring: false,
            critic_loss: None,
            actor_loss: None,
            vae_loss: None,
            optimise_s: None,
            undone: false,
        }
    }

    #[test]
    fn the_schedule_trains_past_exploration_tests_and_stops_at_a_clean_drive() {
        let mut s = Schedule::new(10, 2);
        assert_eq!(s.next(0, true).0, Some(Task::Train));
        // exploring: no test yet, even on a multiple of test_every
        assert_eq!(s.next(2, true).0, Some(Task::Train));
        assert_eq!(s.next(3, false).0, Some(Task::Train));
        assert_eq!(s.next(4, false).0, Some(Task::Test));
        s.test_episode(&rec(30.0, "disengaged:left_lane"));
        s.test_episode(&rec(220.0, "route_complete"));
        let (task, filed) = s.next(4, false);
        assert_eq!(task, Some(Task::Train), "no second test in a row");
        let t = filed.unwrap();
        assert_eq!((t.train_episodes, t.first_disengagement_m), (4, 30.0));
        assert_eq!((t.distance_m, t.disengagements, t.clean), (250.0, 1, false));
        assert_eq!(s.next(5, false).0, Some(Task::Train));
        assert_eq!(s.next(6, false).0, Some(Task::Test));
        s.test_episode(&rec(250.0, "route_complete"));
        let (task, filed) = s.next(6, false);
        assert_eq!(task, None, "a clean drive ends the run");
        assert!(filed.unwrap().clean && s.solved());
        assert_eq!(s.tests.len(), 2);
    }

    #[test]
    fn the_cap_gets_a_final_test_then_stops() {
        let mut s = Schedule::new(3, 5);
        assert_eq!(s.next(0, false).0, Some(Task::Train));
        assert_eq!(s.next(1, false).0, Some(Task::Train));
        assert_eq!(s.next(2, false).0, Some(Task::Train));
        assert_eq!(s.next(3, false).0, Some(Task::Test));
        // a time limit is no disengagement, but not a completed route either
        s.test_episode(&rec(120.0, "time_limit"));
        let (task, filed) = s.next(3, false);
        assert_eq!(task, None);
        let t = filed.unwrap();
        assert!(!t.clean && t.disengagements == 0);
        assert!(!s.solved());
    }
}
