//! The run's record: one [`EpisodeRecord`] per episode and the totals in the shape of the
//! paper's Table I ([`Table`]). `summary.json` is a serialised [`Summary`].

use serde::{Deserialize, Serialize};

use crate::messages::EpisodeTask;

/// One episode, as written to `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// `train` or `test`.
    pub task: EpisodeTask,
    /// The training episode's number, or the test drive's number (both 0-based).
    pub index: u64,
    /// Test drives: the segment (0 until the first disengagement, then 1, ...); 0 for train.
    pub segment: u32,
    /// Where along the route the episode started, metres.
    pub start_m: f32,
    /// Metres driven along the lane (the reward).
    pub distance_m: f32,
    /// Driving time, seconds.
    pub duration_s: f32,
    /// Policy steps.
    pub steps: u32,
    /// Why it ended (`disengaged:left_lane`, `route_complete`, ...).
    pub end: String,
    /// Whether the end counts as a disengagement.
    pub disengagement: bool,
    /// The exploration noise scale during the episode (0 for test episodes).
    pub noise_scale: f32,
    /// Training: a pure exploration episode (noise alone, no policy).
    pub exploring: bool,
    /// Mean critic loss of the optimisation after this episode.
    pub critic_loss: Option<f32>,
    /// Mean actor loss of the optimisation after this episode.
    pub actor_loss: Option<f32>,
    /// VAE state: the VAE's mean loss per frame in its training round after this episode.
    #[serde(default)]
    pub vae_loss: Option<f32>,
    /// Wall-clock seconds of the optimisation after this episode.
    pub optimise_s: Option<f32>,
    /// Whether an undo reverted this episode's task.
    pub undone: bool,
}

/// Training totals (Table I's "Training" columns), over episodes not undone.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct TrainTotals {
    /// Training episodes.
    pub episodes: u64,
    /// Metres driven in training episodes.
    pub distance_m: f32,
    /// Driving time plus optimisation time, seconds.
    pub time_s: f32,
}

/// Test totals (Table I's "Test" columns) of the latest test drive not undone.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct TestTotals {
    /// Which test drive these figures are from (`None`: no test yet).
    pub drive: Option<u64>,
    /// Metres driven over the route in that drive.
    pub distance_m: f32,
    /// Disengagements during that drive.
    pub disengagements: u32,
    /// `distance_m / disengagements`; `None` when there was none (the paper's "-").
    pub meters_per_disengagement: Option<f32>,
}

/// The paper's Table I for one run.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Table {
    /// Training totals.
    pub train: TrainTotals,
    /// Test totals.
    pub test: TestTotals,
}

impl Table {
    /// Compute the table from episode records; undone episodes do not count.
    pub fn from_episodes(episodes: &[EpisodeRecord]) -> Table {
        let live = || episodes.iter().filter(|e| !e.undone);
        let mut train = TrainTotals::default();
        for e in live().filter(|e| e.task == EpisodeTask::Train) {
            train.episodes += 1;
            train.distance_m += e.distance_m;
            train.time_s += e.duration_s + e.optimise_s.unwrap_or(0.0);
        }
        let mut test = TestTotals::default();
        if let Some(last) = live()
            .filter(|e| e.task == EpisodeTask::Test)
            .map(|e| e.index)
            .max()
        {
            test.drive = Some(last);
            for e in live().filter(|e| e.task == EpisodeTask::Test && e.index == last) {
                test.distance_m += e.distance_m;
                test.disengagements += u32::from(e.disengagement);
            }
            test.meters_per_disengagement =
                (test.disengagements > 0).then(|| test.distance_m / test.disengagements as f32);
        }
        Table { train, test }
    }
}

/// Everything `summary.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// The run's id.
    pub run_id: String,
    /// The effective configuration of the run.
    pub config: serde_json::Value,
    /// One record per episode, in the order they ran (undone ones included, marked).
    pub episodes: Vec<EpisodeRecord>,
    /// Totals in the shape of the paper's Table I.
    pub table: Table,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(task: EpisodeTask, index: u64, distance_m: f32, end: &str) -> EpisodeRecord {
        EpisodeRecord {
            task,
            index,
            segment: 0,
            start_m: 0.0,
            distance_m,
            duration_s: distance_m / 2.5,
            steps: 1,
            end: end.into(),
            disengagement: end.starts_with("disengaged"),
            noise_scale: 1.0,
            exploring: false,
            critic_loss: None,
            actor_loss: None,
            vae_loss: None,
            optimise_s: Some(2.0),
            undone: false,
        }
    }

    #[test]
    fn table_counts_live_episodes_and_the_latest_test_drive() {
        let mut eps = vec![
            rec(EpisodeTask::Train, 0, 10.0, "disengaged:left_lane"),
            rec(EpisodeTask::Train, 1, 20.0, "disengaged:left_lane"),
            rec(EpisodeTask::Test, 0, 5.0, "disengaged:left_lane"),
            rec(EpisodeTask::Test, 0, 245.0, "route_complete"),
            rec(EpisodeTask::Train, 2, 30.0, "disengaged:left_lane"),
            rec(EpisodeTask::Test, 1, 100.0, "disengaged:left_lane"),
            rec(EpisodeTask::Test, 1, 50.0, "disengaged:heading_off"),
            rec(EpisodeTask::Test, 1, 100.0, "route_complete"),
        ];
        eps[4].undone = true;
        let t = Table::from_episodes(&eps);
        assert_eq!(t.train.episodes, 2);
        assert_eq!(t.train.distance_m, 30.0);
        assert!((t.train.time_s - (30.0 / 2.5 + 4.0)).abs() < 1e-4);
        assert_eq!(t.test.drive, Some(1));
        assert_eq!(t.test.distance_m, 250.0);
        assert_eq!(t.test.disengagements, 2);
        assert_eq!(t.test.meters_per_disengagement, Some(125.0));
    }

    #[test]
    fn a_clean_test_drive_has_no_meters_per_disengagement() {
        let eps = vec![rec(EpisodeTask::Test, 0, 250.0, "route_complete")];
        let t = Table::from_episodes(&eps);
        assert_eq!(t.test.disengagements, 0);
        assert_eq!(t.test.meters_per_disengagement, None);
        assert_eq!(Table::from_episodes(&[]).test.drive, None);
    }
}
