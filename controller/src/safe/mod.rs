//! The `safe` mode (`docs/safety.md`): a nominal law that goes around what blocks the way
//! ([`route`]), filtered against a braking backup over the held control period ([`filter`],
//! [`backup`]), inside the per-wheel torque box.

pub mod backup;
pub mod bodies;
pub mod filter;
pub mod route;
pub mod tracker;

use filter::{Filter, Filtered};
use route::{Route, Router};

/// The mode's memory across steps.
#[derive(Debug, Clone)]
pub struct SafeMode {
    pub filter: Filter,
    pub router: Router,
    /// The obstacle that made the filter limit the last command.
    limited_by: Option<usize>,
    /// The clearance the last command's prediction guaranteed [m].
    guaranteed: f64,
    /// Brake at the next step whatever the nominal (a body broke its declared speed).
    brake_next: bool,
}

impl SafeMode {
    pub fn new(scenario: &scenario::Scenario) -> Self {
        Self {
            filter: Filter::new(scenario),
            router: Router::new(scenario),
            limited_by: None,
            guaranteed: f64::INFINITY,
            brake_next: false,
        }
    }

    /// The bodies the next step keeps clear of; `brake`: one of them broke its declared speed.
    pub fn set_bodies(&mut self, reaches: &[bodies::Reach], brake: bool) {
        self.filter.set_bodies(reaches);
        // A breach stands until a step has braked for it.
        self.brake_next |= brake;
    }

    pub fn reset(&mut self) {
        self.router.reset();
        self.limited_by = None;
        self.guaranteed = f64::INFINITY;
    }

    /// The route at position `p` (after the last command's verdict).
    pub fn route(&mut self, p: [f64; 2], goal: [f64; 2]) -> Route {
        self.router.update(p, goal, self.filter.discs(), self.limited_by)
    }

    pub fn filter(&mut self, s: &crate::model::State, nominal: crate::transform::Torques) -> Filtered {
        let out = self.filter.filter(s, nominal, self.guaranteed, std::mem::take(&mut self.brake_next));
        self.limited_by = out.limited_by;
        self.guaranteed = out.prediction.obstacles_clearance;
        out
    }
}
