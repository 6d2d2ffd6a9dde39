//! The trait every method's settings type implements: what the training loop asks of a
//! method's settings (its batch, its update, its bounds, its estimator).

use policy::ControllerClass;

use super::{BatchSettings, Estimator};
use crate::error::TrainError;
use crate::update::UpdateSettings;
use crate::vocab::Exploration;

/// What every method's settings type tells the loop; [`super::registry::MethodSettings`] holds one of
/// them. Each type keeps its fields' bounds in `validate`, so that a setting that does not
/// apply to a method has no field to be written into.
pub trait MethodConfig {
    /// The batch of a gradient method (None: the method sizes its batch itself, and its
    /// controllers are linear, in parameter exploration).
    fn batch_settings(&self) -> Option<&BatchSettings> {
        None
    }
    /// Rollouts one update uses.
    fn batch(&self) -> usize {
        self.batch_settings().map_or(0, |b| b.samples)
    }
    /// The most rollouts one iteration takes: its batch grows to it, `batch()` at a time, with
    /// [`MethodConfig::stop_error`].
    fn max_batch(&self) -> usize {
        self.bq()
            .map_or(self.batch(), |b| b.max_batch(self.batch()))
    }
    /// `--stop-error` of a BPG method: the iteration stops sampling once the posterior's
    /// expected squared error of the gradient is at most this fraction of its squared norm
    /// (None: every batch has `batch()` rollouts).
    fn stop_error(&self) -> Option<f64> {
        self.bq()
            .and_then(|b| (b.stop_error > 0.0).then_some(b.stop_error))
    }
    /// Where the exploration noise enters.
    fn exploration(&self) -> Exploration {
        self.batch_settings()
            .map_or(Exploration::Parameter, |b| b.exploration)
    }
    /// Class of the controllers.
    fn policy(&self) -> ControllerClass {
        self.batch_settings()
            .map_or(ControllerClass::Linear, |b| b.policy)
    }
    /// The policy update, for methods whose estimate is a gradient (None: the estimate is the
    /// step itself, as ARS's).
    fn update(&self) -> Option<&UpdateSettings>;
    fn update_mut(&mut self) -> Option<&mut UpdateSettings>;
    /// Fewest rollouts a (last, partial) batch needs to make an update.
    fn min_batch(&self) -> usize {
        1
    }
    /// The controllers act on normalised features (ARS V2's normaliser, or a gradient
    /// method's `--normalise-features`): the policy carries the normaliser and stays linear.
    fn normalises_features(&self) -> bool {
        self.batch_settings().is_some_and(|b| b.normalise_features)
    }
    /// The Bayesian quadrature of a BPG method (off-bpg, bpg).
    fn bq(&self) -> Option<&super::bq::BqSettings> {
        None
    }
    /// Candidate start states per active pick (off-bpg's `--start-pool`; 1 elsewhere).
    fn start_pool(&self) -> usize {
        1
    }
    /// Check every field: lower and upper bounds, and the fields' agreement with each other.
    fn validate(&self) -> Result<(), TrainError>;
    /// The estimator these settings describe (validated settings).
    fn build(&self) -> Box<dyn Estimator>;
}
