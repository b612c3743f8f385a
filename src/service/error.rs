//! [`ServiceError`]: what a service call can fail with. Client errors carry the field and the
//! reason; internal failures keep their source, so that the cause chain reaches the log (once,
//! by the HTTP layer's error logger), not a string of it.

use thiserror::Error;

use crate::cancel::Cancelled;
use crate::domain::DomainError;
use crate::mission::MissionError;
use crate::store::StoreError;

#[derive(Debug, Error)]
pub enum ServiceError {
    #[error("{what} not found")]
    NotFound { what: String },
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("{0}")]
    Conflict(String),
    /// More than a documented maximum in one request.
    #[error("{0}")]
    TooLarge(String),
    #[error("storage")]
    Store(#[from] StoreError),
    /// Engine work stopped before its end (deadline, client gone, shutdown); nothing was stored.
    #[error("{0}")]
    Cancelled(#[from] Cancelled),
    /// The engine failed on data the service had accepted.
    #[error("engine")]
    Engine(#[source] MissionError),
    /// An engine job ended without an answer (it panicked).
    #[error("engine job")]
    Job(#[source] tokio::task::JoinError),
}

impl ServiceError {
    pub(crate) fn not_found(what: impl Into<String>) -> Self {
        ServiceError::NotFound { what: what.into() }
    }

    pub(crate) fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        ServiceError::Invalid {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

impl From<DomainError> for ServiceError {
    fn from(err: DomainError) -> Self {
        ServiceError::Invalid {
            field: err.field().to_string(),
            reason: err.to_string(),
        }
    }
}

impl From<MissionError> for ServiceError {
    fn from(err: MissionError) -> Self {
        match err {
            MissionError::Domain(e) => e.into(),
            MissionError::Invalid { field, reason } => ServiceError::Invalid { field, reason },
            other => match other.cancelled() {
                Some(c) => ServiceError::Cancelled(c),
                None => ServiceError::Engine(other),
            },
        }
    }
}
