//! Enforcement of tokens on every `/v1` route (see [`crate::auth`] for what a token is).
//!
//! The scope a request needs follows from its route: `/v1/tokens` needs `admin`; any other
//! `/v1` route needs `read` for GET and `write` otherwise; `/metrics` needs `read` unless
//! `--metrics-public`; the dashboard's static files, `/healthz` and `/openapi.yaml` are open.
//! No token, a malformed, unknown or revoked one: 401 with `WWW-Authenticate: Bearer`. A token
//! without the scope: 403. A token limited to missions asking for another one: 404, as if it
//! did not exist; it cannot create missions (403) and lists only its own.
//!
//! Without `--no-auth`, a request without a token is served only while the database holds no
//! active token and the daemon listens on a loopback address (the start-up refuses any other
//! address in that state). Every write is logged with the token's name, the route, the mission
//! and the status (target `cocoa::audit`).

use axum::extract::{Request, State};
use axum::http::{Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::AppState;
use super::error::ApiError;
use crate::auth::{Principal, Scope};

/// How requests are authenticated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AuthPolicy {
    /// `--no-auth`: every request is served, tokens are not checked.
    pub disabled: bool,
    /// The daemon listens on a loopback address (requests without a token are served there
    /// while the database holds no active token).
    pub loopback: bool,
    /// `--metrics-public`: `/metrics` needs no token.
    pub metrics_public: bool,
}

impl Default for AuthPolicy {
    /// A loopback daemon with tokens enforced once there are any.
    fn default() -> Self {
        AuthPolicy {
            disabled: false,
            loopback: true,
            metrics_public: false,
        }
    }
}

/// The scope a request needs, `None` for open routes.
pub fn required_scope(method: &Method, path: &str, metrics_public: bool) -> Option<Scope> {
    if path == "/metrics" {
        return (!metrics_public).then_some(Scope::Read);
    }
    if path != "/v1" && !path.starts_with("/v1/") {
        return None;
    }
    if path == "/v1/tokens" || path.starts_with("/v1/tokens/") {
        return Some(Scope::Admin);
    }
    Some(if matches!(*method, Method::GET | Method::HEAD) {
        Scope::Read
    } else {
        Scope::Write
    })
}

/// The mission a `/v1/missions/{id}...` path names, if its id parses.
fn mission_of(path: &str) -> Option<i64> {
    path.strip_prefix("/v1/missions/")?
        .split('/')
        .next()?
        .parse()
        .ok()
}

/// Who `authorization` (the header's value, if any) stands for.
async fn principal(state: &AppState, authorization: Option<&str>) -> Result<Principal, ApiError> {
    if state.auth.disabled {
        return Ok(Principal::Anonymous);
    }
    let internal = ApiError::from;
    match authorization {
        None => {
            if state.auth.loopback && !state.tokens.any_active().await.map_err(internal)? {
                Ok(Principal::Anonymous)
            } else {
                Err(ApiError::unauthorized(
                    "a token is required: send Authorization: Bearer <token> (cocoa token create makes one)",
                ))
            }
        }
        Some(value) => {
            let Some(secret) = value
                .strip_prefix("Bearer ")
                .or_else(|| value.strip_prefix("bearer "))
            else {
                return Err(ApiError::unauthorized(
                    "the Authorization header must be Bearer <token>",
                ));
            };
            state
                .tokens
                .authenticate(secret.trim())
                .await
                .map_err(internal)?
                .ok_or_else(|| ApiError::unauthorized("the token is unknown or revoked"))
        }
    }
}

/// Authenticates, authorises and audits a request.
pub async fn enforce(State(state): State<AppState>, mut request: Request, next: Next) -> Response {
    let method = request.method().clone();
    let path = request.uri().path().to_string();
    let Some(needed) = required_scope(&method, &path, state.auth.metrics_public) else {
        return next.run(request).await;
    };
    let authorization = request
        .headers()
        .get(header::AUTHORIZATION)
        .map(|v| v.to_str().unwrap_or("").to_string());
    let who = match principal(&state, authorization.as_deref()).await {
        Ok(p) => p,
        Err(refusal) => return refusal.into_response(),
    };
    let mission = mission_of(&path);
    let refusal = if !who.allows(needed) {
        Some(ApiError::status(
            StatusCode::FORBIDDEN,
            "forbidden",
            format!("this token's scope does not cover this route (it needs {needed})"),
        ))
    } else if mission.is_some_and(|id| !who.sees(id)) {
        Some(ApiError::not_found(format!(
            "mission {} not found",
            mission.unwrap_or_default()
        )))
    } else if method == Method::POST && path == "/v1/missions" && who.limited_token().is_some() {
        Some(ApiError::status(
            StatusCode::FORBIDDEN,
            "forbidden",
            "a token limited to missions cannot create missions",
        ))
    } else {
        None
    };
    let write = needed >= Scope::Write;
    let response = match refusal {
        Some(refusal) => refusal.into_response(),
        None => {
            request.extensions_mut().insert(who.clone());
            next.run(request).await
        }
    };
    if write {
        tracing::info!(
            target: "cocoa::audit",
            token = who.name(),
            method = %method,
            route = %path,
            mission = mission.map(|m| m.to_string()).unwrap_or_else(|| "-".into()),
            status = response.status().as_u16(),
            "write"
        );
    }
    response
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn routes_need_the_scope_of_what_they_do() {
        let get = Method::GET;
        let post = Method::POST;
        assert_eq!(required_scope(&get, "/", false), None);
        assert_eq!(required_scope(&get, "/dashboard/app.js", false), None);
        assert_eq!(required_scope(&get, "/healthz", false), None);
        assert_eq!(required_scope(&get, "/openapi.yaml", false), None);
        assert_eq!(required_scope(&get, "/metrics", false), Some(Scope::Read));
        assert_eq!(required_scope(&get, "/metrics", true), None);
        assert_eq!(
            required_scope(&get, "/v1/missions", false),
            Some(Scope::Read)
        );
        assert_eq!(
            required_scope(&post, "/v1/missions/3/trials", false),
            Some(Scope::Write)
        );
        assert_eq!(
            required_scope(&Method::DELETE, "/v1/missions/3", false),
            Some(Scope::Write)
        );
        assert_eq!(
            required_scope(&get, "/v1/tokens", false),
            Some(Scope::Admin)
        );
        assert_eq!(
            required_scope(&Method::DELETE, "/v1/tokens/x", false),
            Some(Scope::Admin)
        );
        assert_eq!(required_scope(&get, "/v1x", false), None);
    }

    #[test]
    fn the_mission_of_a_path() {
        assert_eq!(mission_of("/v1/missions/12/trials/3"), Some(12));
        assert_eq!(mission_of("/v1/missions/12"), Some(12));
        assert_eq!(mission_of("/v1/missions"), None);
        assert_eq!(mission_of("/v1/missions/abc"), None);
    }
}
