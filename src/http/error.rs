//! One error type for every handler: an `application/problem+json` body with a stable `type`,
//! the status, a message that names the offending field, and the field itself.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;

use crate::cancel::Cancelled;
use crate::service::ServiceError;
use crate::store::StoreError;

/// The body of every error response (RFC 9457 problem details).
#[derive(Debug, Serialize, ToSchema)]
pub struct Problem {
    /// Stable machine-readable kind, e.g. `/problems/invalid-request`.
    #[serde(rename = "type")]
    pub kind: String,
    pub title: String,
    pub status: u16,
    /// What is wrong, naming the field.
    pub detail: String,
    /// The offending field (a path such as `species[1].traits[0]`), when there is one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

/// The errors any route under `/v1` may answer (for the OpenAPI document); write routes add
/// [`WriteErrors`]. None of them changes anything.
#[derive(utoipa::IntoResponses)]
#[allow(dead_code)]
pub enum Errors {
    /// Invalid path, query or body: the detail names the field.
    #[response(status = 400, content_type = "application/problem+json")]
    Invalid(Problem),
    /// No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).
    #[response(status = 401, content_type = "application/problem+json")]
    Unauthorized(Problem),
    /// The token's scope does not cover the route; for writes also a token limited to missions
    /// creating one, or a write from another origin (a web page).
    #[response(status = 403, content_type = "application/problem+json")]
    Forbidden(Problem),
    /// No such mission, trial, demonstration or token.
    #[response(status = 404, content_type = "application/problem+json")]
    NotFound(Problem),
    /// The request target is over 60 KiB.
    #[response(status = 414, content_type = "application/problem+json")]
    UriTooLong(Problem),
    /// The `Host` is not one this daemon serves (see `--allowed-host`).
    #[response(status = 421, content_type = "application/problem+json")]
    Misdirected(Problem),
    /// The headers are over 64 KiB.
    #[response(status = 431, content_type = "application/problem+json")]
    HeadersTooLarge(Problem),
    /// Busy, past the deadline, or stopping: retry after `Retry-After` seconds.
    #[response(status = 503, content_type = "application/problem+json")]
    Unavailable(Problem),
}

/// The errors only a write route adds to [`Errors`] (for the OpenAPI document).
#[derive(utoipa::IntoResponses)]
#[allow(dead_code)]
pub enum WriteErrors {
    /// The body did not arrive in full within `--body-timeout`.
    #[response(status = 408, content_type = "application/problem+json")]
    RequestTimeout(Problem),
    /// Conflict with the current state (e.g. a completed trial, no robot free, a taken name).
    #[response(status = 409, content_type = "application/problem+json")]
    Conflict(Problem),
    /// The body, or the number of items in it, is over the limit.
    #[response(status = 413, content_type = "application/problem+json")]
    TooLarge(Problem),
    /// The body's `Content-Type` is missing or not accepted.
    #[response(status = 415, content_type = "application/problem+json")]
    UnsupportedMediaType(Problem),
}

#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    code: &'static str,
    detail: String,
    field: Option<String>,
    /// Seconds for a `Retry-After` header (503s).
    retry_after: Option<u32>,
    /// The cause of a 500, for the log (never for the client).
    cause: Option<InternalCause>,
}

/// The cause of an internal error, carried in the response's extensions to [`log_internal`],
/// which logs it once, with its cause chain, inside the request's trace span.
#[derive(Debug, Clone)]
pub struct InternalCause(pub std::sync::Arc<dyn std::error::Error + Send + Sync>);

impl std::fmt::Display for InternalCause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)?;
        let mut source = self.0.source();
        while let Some(cause) = source {
            write!(f, ": {cause}")?;
            source = cause.source();
        }
        Ok(())
    }
}

/// Middleware (inside the trace layer): logs the cause of every 500 once, with its chain.
pub async fn log_internal(
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let response = next.run(request).await;
    if let Some(cause) = response.extensions().get::<InternalCause>() {
        tracing::error!(error = %cause, "internal error");
    }
    response
}

impl ApiError {
    /// 503 with `Retry-After`: the work could not be done now and nothing was changed.
    pub fn unavailable(code: &'static str, detail: impl Into<String>, retry_after: u32) -> Self {
        ApiError {
            status: StatusCode::SERVICE_UNAVAILABLE,
            code,
            detail: detail.into(),
            field: None,
            retry_after: Some(retry_after),
            cause: None,
        }
    }

    pub fn invalid(field: impl Into<String>, detail: impl Into<String>) -> Self {
        ApiError {
            status: StatusCode::BAD_REQUEST,
            code: "invalid-request",
            detail: detail.into(),
            field: Some(field.into()),
            retry_after: None,
            cause: None,
        }
    }

    pub fn malformed(detail: impl Into<String>, field: Option<String>) -> Self {
        ApiError {
            status: StatusCode::BAD_REQUEST,
            code: "malformed-body",
            detail: detail.into(),
            field,
            retry_after: None,
            cause: None,
        }
    }

    /// 401 with `WWW-Authenticate: Bearer`: no token, or one that is not valid.
    pub fn unauthorized(detail: impl Into<String>) -> Self {
        ApiError {
            status: StatusCode::UNAUTHORIZED,
            code: "unauthorized",
            detail: detail.into(),
            field: None,
            retry_after: None,
            cause: None,
        }
    }

    pub fn not_found(detail: impl Into<String>) -> Self {
        ApiError {
            status: StatusCode::NOT_FOUND,
            code: "not-found",
            detail: detail.into(),
            field: None,
            retry_after: None,
            cause: None,
        }
    }

    pub fn status(status: StatusCode, code: &'static str, detail: impl Into<String>) -> Self {
        ApiError {
            status,
            code,
            detail: detail.into(),
            field: None,
            retry_after: None,
            cause: None,
        }
    }

    /// 500: the cause goes to the log (once, by the error-logging middleware), not to the client.
    pub fn internal(cause: impl std::error::Error + Send + Sync + 'static) -> Self {
        ApiError {
            status: StatusCode::INTERNAL_SERVER_ERROR,
            code: "internal",
            detail: "internal error; see the server log".into(),
            field: None,
            retry_after: None,
            cause: Some(InternalCause(std::sync::Arc::new(cause))),
        }
    }
}

impl From<ServiceError> for ApiError {
    fn from(err: ServiceError) -> Self {
        match err {
            ServiceError::NotFound { what } => ApiError::not_found(format!("{what} not found")),
            ServiceError::Invalid { field, reason } => {
                let detail = if reason.starts_with(&field) {
                    reason
                } else {
                    format!("{field}: {reason}")
                };
                ApiError::invalid(field, detail)
            }
            ServiceError::Conflict(detail) => {
                ApiError::status(StatusCode::CONFLICT, "conflict", detail)
            }
            ServiceError::TooLarge(detail) => {
                ApiError::status(StatusCode::PAYLOAD_TOO_LARGE, "payload-too-large", detail)
            }
            ServiceError::Store(e) if e.is_unavailable() => {
                // Logged (the client sees no internals): a database away for long is an
                // operator's business.
                tracing::warn!(error = %e, "database unavailable");
                ApiError::unavailable(
                    "database-unavailable",
                    "the database is busy or cannot be reached; nothing was changed; retry",
                    2,
                )
            }
            ServiceError::Cancelled(Cancelled::Deadline) => ApiError::unavailable(
                "timeout",
                "the engine work ran past its deadline and was stopped; nothing was stored",
                5,
            ),
            ServiceError::Cancelled(Cancelled::Requested) => ApiError::unavailable(
                "cancelled",
                "the engine work was cancelled (the daemon is stopping); nothing was stored",
                5,
            ),
            other => ApiError::internal(other),
        }
    }
}

impl From<StoreError> for ApiError {
    fn from(err: StoreError) -> Self {
        ServiceError::from(err).into()
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let title = self
            .status
            .canonical_reason()
            .unwrap_or("error")
            .to_string();
        let body = Problem {
            kind: format!("/problems/{}", self.code),
            title,
            status: self.status.as_u16(),
            detail: self.detail,
            field: self.field,
        };
        let mut response = (self.status, axum::Json(body)).into_response();
        response.headers_mut().insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/problem+json"),
        );
        if self.status == StatusCode::UNAUTHORIZED {
            response.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static("Bearer realm=\"cocoa\""),
            );
        }
        if let Some(cause) = self.cause {
            response.extensions_mut().insert(cause);
        }
        if let Some(seconds) = self.retry_after {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(seconds));
        }
        response
    }
}
