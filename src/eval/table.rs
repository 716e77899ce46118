//! The arithmetic of `l2d eval`'s table: per-seed results, their means per model, metres per
//! disengagement, and the Markdown in the shape of the paper's Table I.
//!
//! - Training columns (learners only): training episodes until the first clean test drive
//!   (or the cap), metres driven in them, and their time (simulated driving time plus the
//!   wall-clock optimisation time after each, as `summary.json`'s table counts it).
//! - Test columns: the final test drive over the whole route, continuing after every
//!   disengagement: its metres and disengagements.
//! - Means are over seeds. Metres per disengagement of a model is pooled, total metres over
//!   total disengagements (the mean distance over the mean count): a seed with a clean
//!   drive has no ratio of its own, and pooling keeps its metres in. No disengagement at all
//!   is the paper's "-", which beats any number.

use serde::{Deserialize, Serialize};

/// The four rows of the paper's table.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Model {
    /// The random policy (exploration noise alone).
    Random,
    /// The zero policy (straight ahead at a constant speed).
    Zero,
    /// DDPG from pixels.
    Pixels,
    /// DDPG from the VAE's latent.
    Vae,
}

impl Model {
    /// `random`, `zero`, `pixels`, `vae`.
    pub fn name(self) -> &'static str {
        match self {
            Model::Random => "random",
            Model::Zero => "zero",
            Model::Pixels => "pixels",
            Model::Vae => "vae",
        }
    }

    /// The row's label in the paper.
    pub fn label(self) -> &'static str {
        match self {
            Model::Random => "Random Policy",
            Model::Zero => "Zero Policy",
            Model::Pixels => "Deep RL from Pixels",
            Model::Vae => "Deep RL from VAE",
        }
    }

    /// Whether it learns (has training columns).
    pub fn learns(self) -> bool {
        matches!(self, Model::Pixels | Model::Vae)
    }
}

/// One test drive over the route during a learner's run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TestDrive {
    /// Training episodes done before this test.
    pub train_episodes: u64,
    /// Metres driven before the first disengagement (the whole drive when there was none).
    pub first_disengagement_m: f32,
    /// Metres driven over the route in all.
    pub distance_m: f32,
    /// Disengagements.
    pub disengagements: u32,
    /// The route was completed with no disengagement.
    pub clean: bool,
}

/// `distance / disengagements`; `None` with no disengagement (the paper's "-").
pub fn meters_per_disengagement(distance_m: f64, disengagements: f64) -> Option<f64> {
    (disengagements > 0.0).then(|| distance_m / disengagements)
}

/// One model on one seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedResult {
    /// The run's seed (network initialisation, noise, training roads and the test route).
    pub seed: u64,
    /// The run folder.
    pub run_dir: String,
    /// Training episodes (learners).
    pub train_episodes: Option<u64>,
    /// Metres driven in training (learners).
    pub train_distance_m: Option<f64>,
    /// Training time, seconds: driving plus optimisation (learners).
    pub train_time_s: Option<f64>,
    /// Metres driven in the final test drive.
    pub test_distance_m: f64,
    /// Disengagements in the final test drive.
    pub test_disengagements: u32,
    /// `test_distance_m / test_disengagements`, `None` when there was none.
    pub test_meters_per_disengagement: Option<f64>,
    /// Learners: the final test drive was clean before the episode cap.
    pub solved: Option<bool>,
    /// Learners: every test drive of the run, in order.
    pub tests: Vec<TestDrive>,
    /// Wall-clock seconds the run took.
    pub wall_time_s: f64,
}

/// One model: means over seeds and the per-seed values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// Which model.
    pub model: Model,
    /// Mean training episodes (learners).
    pub train_episodes: Option<f64>,
    /// Mean training metres (learners).
    pub train_distance_m: Option<f64>,
    /// Mean training seconds (learners).
    pub train_time_s: Option<f64>,
    /// Mean test metres.
    pub test_distance_m: f64,
    /// Mean test disengagements.
    pub test_disengagements: f64,
    /// Pooled metres per disengagement (see the module documentation); `None`: none at all.
    pub test_meters_per_disengagement: Option<f64>,
    /// Learners: seeds whose run reached a clean test drive.
    pub solved: Option<usize>,
    /// The seeds' results.
    pub per_seed: Vec<SeedResult>,
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v {
        s += x;
        n += 1;
    }
    (n > 0).then(|| s / n as f64)
}

impl Row {
    /// The row of `model` from its seeds' results (at least one).
    pub fn new(model: Model, per_seed: Vec<SeedResult>) -> Row {
        let m = |f: &dyn Fn(&SeedResult) -> Option<f64>| -> Option<f64> {
            let vals: Vec<f64> = per_seed.iter().filter_map(f).collect();
            (vals.len() == per_seed.len())
                .then(|| mean(vals.into_iter()))
                .flatten()
        };
        let test_distance_m = m(&|r| Some(r.test_distance_m)).unwrap_or(0.0);
        let test_disengagements = m(&|r| Some(f64::from(r.test_disengagements))).unwrap_or(0.0);
        Row {
            model,
            train_episodes: m(&|r| r.train_episodes.map(|e| e as f64)),
            train_distance_m: m(&|r| r.train_distance_m),
            train_time_s: m(&|r| r.train_time_s),
            test_distance_m,
            test_disengagements,
            test_meters_per_disengagement: meters_per_disengagement(
                test_distance_m,
                test_disengagements,
            ),
            solved: model
                .learns()
                .then(|| per_seed.iter().filter(|r| r.solved == Some(true)).count()),
            per_seed,
        }
    }

    /// Metres per disengagement as a comparable number: infinite with none.
    pub fn score(&self) -> f64 {
        self.test_meters_per_disengagement.unwrap_or(f64::INFINITY)
    }
}

/// `DIR/table.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalTable {
    /// The seeds run.
    pub seeds: Vec<u64>,
    /// The test route's length, metres.
    pub route_length_m: f32,
    /// The learners' training episode cap.
    pub max_train_episodes: u32,
    /// Tests after every this many training episodes.
    pub test_every: u32,
    /// Wall-clock seconds of the runs in the table (those done by earlier invocations
    /// included).
    pub wall_time_s: f64,
    /// One row per model.
    pub rows: Vec<Row>,
}

fn num(v: Option<f64>, digits: usize, unit: &str) -> String {
    match v {
        Some(v) => format!("{v:.digits$}{unit}"),
        None => "-".into(),
    }
}

/// A duration as the paper writes it: `37 min`, or seconds below two minutes.
pub fn minutes(s: Option<f64>) -> String {
    match s {
        Some(s) if s >= 120.0 => format!("{:.0} min", s / 60.0),
        Some(s) => format!("{s:.0} s"),
        None => "-".into(),
    }
}

impl EvalTable {
    /// The row of a model.
    pub fn row(&self, model: Model) -> Option<&Row> {
        self.rows.iter().find(|r| r.model == model)
    }

    /// The paper's orderings in test metres per disengagement, one line each for the pairs
    /// present: the zero policy against random, each learner against zero.
    pub fn comparisons(&self) -> Vec<String> {
        let pairs = [
            (Model::Zero, Model::Random),
            (Model::Pixels, Model::Zero),
            (Model::Vae, Model::Zero),
        ];
        let show = |r: &Row| num(r.test_meters_per_disengagement, 1, " m");
        pairs
            .iter()
            .filter_map(|&(a, b)| {
                let (ra, rb) = (self.row(a)?, self.row(b)?);
                Some(format!(
                    "{} {} {} in test metres per disengagement ({} against {})",
                    a.name(),
                    if ra.score() > rb.score() {
                        "beats"
                    } else {
                        "does not beat"
                    },
                    b.name(),
                    show(ra),
                    show(rb)
                ))
            })
            .collect()
    }

    /// The table as Markdown: the paper's Table I with the means, then the per-seed values.
    pub fn markdown(&self) -> String {
        let seeds: Vec<String> = self.seeds.iter().map(u64::to_string).collect();
        let mut s = format!(
            "Means over {} seeds ({}); {:.0} m test route; learners trained until a test drive \
             completed the route with no disengagement (test after every {} training \
             episode{}, at most {}).\n\n",
            self.seeds.len(),
            seeds.join(", "),
            self.route_length_m,
            self.test_every,
            if self.test_every == 1 { "" } else { "s" },
            self.max_train_episodes
        );
        s += "| | Training | | | Test | |\n";
        s += "|---|---|---|---|---|---|\n";
        s += "| **Model** | **Episodes** | **Distance** | **Time** | **Meters per Disengagement** | **# Disengagements** |\n";
        for r in &self.rows {
            s += &format!(
                "| {} | {} | {} | {} | {} | {} |\n",
                r.model.label(),
                num(r.train_episodes, 1, ""),
                num(r.train_distance_m, 1, " m"),
                minutes(r.train_time_s),
                num(r.test_meters_per_disengagement, 1, ""),
                num(Some(r.test_disengagements), 1, ""),
            );
        }
        s += "\nPer seed (learners: solved = a clean test drive before the cap):\n\n";
        s += "| Model | Seed | Episodes | Distance | Time | Test distance | Meters per Disengagement | # Disengagements | Solved |\n";
        s += "|---|---|---|---|---|---|---|---|---|\n";
        for r in &self.rows {
            for p in &r.per_seed {
                s += &format!(
                    "| {} | {} | {} | {} | {} | {:.1} m | {} | {} | {} |\n",
                    r.model.label(),
                    p.seed,
                    p.train_episodes.map_or("-".into(), |e| e.to_string()),
                    num(p.train_distance_m, 1, " m"),
                    minutes(p.train_time_s),
                    p.test_distance_m,
                    num(p.test_meters_per_disengagement, 1, ""),
                    p.test_disengagements,
                    match p.solved {
                        Some(true) => "yes",
                        Some(false) => "no",
                        None => "-",
                    }
                );
            }
        }
        s += "\nTraining time is simulated driving time plus the wall-clock optimisation time \
              after each episode. Meters per disengagement of a model is its seeds' total test \
              metres over their total disengagements; \"-\": no disengagement.\n";
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seed(seed: u64, train: Option<(u64, f64, f64)>, dist: f64, dis: u32) -> SeedResult {
        SeedResult {
            seed,
            run_dir: format!("s{seed}"),
            train_episodes: train.map(|t| t.0),
            train_distance_m: train.map(|t| t.1),
            train_time_s: train.map(|t| t.2),
            test_distance_m: dist,
            test_disengagements: dis,
            test_meters_per_disengagement: meters_per_disengagement(dist, f64::from(dis)),
            solved: train.map(|_| dis == 0),
            tests: vec![],
            wall_time_s: 1.0,
        }
    }

    #[test]
    fn rows_hold_means_per_seed_values_and_pooled_meters_per_disengagement() {
        let r = Row::new(
            Model::Pixels,
            vec![
                seed(1, Some((10, 100.0, 600.0)), 250.0, 0),
                seed(2, Some((20, 300.0, 1200.0)), 250.0, 2),
                seed(3, Some((30, 200.0, 900.0)), 200.0, 3),
            ],
        );
        assert_eq!(r.train_episodes, Some(20.0));
        assert_eq!(r.train_distance_m, Some(200.0));
        assert_eq!(r.train_time_s, Some(900.0));
        assert!((r.test_distance_m - 700.0 / 3.0).abs() < 1e-9);
        assert!((r.test_disengagements - 5.0 / 3.0).abs() < 1e-9);
        // 700 m over 5 disengagements, not the mean of 125 and 66.7 (seed 1 has no ratio)
        assert!((r.test_meters_per_disengagement.unwrap() - 140.0).abs() < 1e-9);
        assert_eq!(r.solved, Some(1));
        assert_eq!(r.per_seed[1].test_meters_per_disengagement, Some(125.0));
        assert_eq!(r.per_seed[0].test_meters_per_disengagement, None);
    }

    #[test]
    fn no_disengagement_is_a_dash_that_beats_any_ratio() {
        assert_eq!(meters_per_disengagement(250.0, 0.0), None);
        assert_eq!(meters_per_disengagement(250.0, 4.0), Some(62.5));
        let clean = Row::new(Model::Vae, vec![seed(1, Some((5, 50.0, 60.0)), 250.0, 0)]);
        let zero = Row::new(Model::Zero, vec![seed(1, None, 250.0, 10)]);
        assert_eq!(clean.test_meters_per_disengagement, None);
        assert!(clean.score() > zero.score());
        assert_eq!(zero.train_episodes, None);
        assert_eq!(zero.solved, None);
        let t = EvalTable {
            seeds: vec![1],
            route_length_m: 250.0,
            max_train_episodes: 40,
            test_every: 1,
            wall_time_s: 3.0,
            rows: vec![zero, clean],
        };
        let md = t.markdown();
        assert!(
            md.contains("| Zero Policy | - | - | - | 25.0 | 10.0 |"),
            "{md}"
        );
        assert!(
            md.contains("| Deep RL from VAE | 5.0 | 50.0 m | 60 s | - | 0.0 |"),
            "{md}"
        );
        assert_eq!(
            t.comparisons(),
            ["vae beats zero in test metres per disengagement (- against 25.0 m)"]
        );
        let back: EvalTable = serde_json::from_str(&serde_json::to_string(&t).unwrap()).unwrap();
        assert_eq!(back, t);
        let json = serde_json::to_value(&t).unwrap();
        assert_eq!(json["rows"][1]["model"], "vae");
        assert!(json["rows"][1]["test_meters_per_disengagement"].is_null());
    }

    #[test]
    fn durations_read_as_in_the_paper() {
        assert_eq!(minutes(Some(37.0 * 60.0)), "37 min");
        assert_eq!(minutes(Some(95.0)), "95 s");
        assert_eq!(minutes(None), "-");
    }
}
