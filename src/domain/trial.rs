//! What a trial is and where it came from: [`TrialStatus`] and [`TrialSource`], named as the
//! API and the database spell them, and the [`Predicted`] reward of a task.

use serde::{Deserialize, Serialize};

/// A trial's state: pending (robots reserved, rewards awaited), completed, abandoned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrialStatus {
    Pending,
    Completed,
    Abandoned,
}

/// Who chose a trial's allocation: the service (`suggested`) or someone else (`external`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrialSource {
    Suggested,
    External,
}

/// The model's prediction of one task's reward when a trial was proposed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Predicted {
    pub mean: f64,
    pub std: f64,
}

impl TrialStatus {
    pub const ALL: [TrialStatus; 3] = [
        TrialStatus::Pending,
        TrialStatus::Completed,
        TrialStatus::Abandoned,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            TrialStatus::Pending => "pending",
            TrialStatus::Completed => "completed",
            TrialStatus::Abandoned => "abandoned",
        }
    }

    pub fn parse(text: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.as_str() == text)
    }
}

impl TrialSource {
    pub fn as_str(self) -> &'static str {
        match self {
            TrialSource::Suggested => "suggested",
            TrialSource::External => "external",
        }
    }

    pub fn parse(text: &str) -> Option<Self> {
        [TrialSource::Suggested, TrialSource::External]
            .into_iter()
            .find(|s| s.as_str() == text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for s in TrialStatus::ALL {
            assert_eq!(TrialStatus::parse(s.as_str()), Some(s));
            assert_eq!(serde_json::to_value(s).unwrap(), s.as_str());
        }
        for s in [TrialSource::Suggested, TrialSource::External] {
            assert_eq!(TrialSource::parse(s.as_str()), Some(s));
        }
        assert_eq!(TrialStatus::parse("done"), None);
    }
}
