//! Which control law runs. The names are declared here once: the scenario key, the command lines
//! and the reports all use [`ControllerKind::name`].

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer};

/// The paper's three controllers and the `safe` mode built on them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ControllerKind {
    /// eq:16, no QP.
    Nominal,
    /// The gamma-m QP with the CLF row only.
    ClfQp,
    /// The gamma-m QP with the CLF row and one CBF row per obstacle.
    ClfCbfQp,
    /// A circulating nominal law filtered against a braking backup over the held interval, within
    /// the torque box (`docs/safety.md`).
    Safe,
}

impl ControllerKind {
    pub const ALL: [ControllerKind; 4] = [Self::Nominal, Self::ClfQp, Self::ClfCbfQp, Self::Safe];
    /// The paper's three, whose trajectories reproduce its figures.
    pub const PAPER: [ControllerKind; 3] = [Self::Nominal, Self::ClfQp, Self::ClfCbfQp];

    pub fn name(self) -> &'static str {
        match self {
            Self::Nominal => "nominal",
            Self::ClfQp => "clf-qp",
            Self::ClfCbfQp => "clf-cbf-qp",
            Self::Safe => "safe",
        }
    }

    /// `nominal, clf-qp, clf-cbf-qp or safe`, for error messages.
    pub fn expected() -> String {
        let names: Vec<&str> = Self::ALL.iter().map(|k| k.name()).collect();
        format!("{} or {}", names[..names.len() - 1].join(", "), names[names.len() - 1])
    }
}

impl fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ControllerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| format!("unknown controller `{s}` (expected {})", Self::expected()))
    }
}

impl<'de> Deserialize<'de> for ControllerKind {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        String::deserialize(d)?.parse().map_err(serde::de::Error::custom)
    }
}
