//! `/v1/tokens`: create, list and revoke API tokens (admin scope; see [`crate::auth`]).

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;

use super::AppState;
use super::dto::{CreateTokenBody, CreatedToken, TokenList, TokenView};
use super::error::{ApiError, Errors, WriteErrors};
use super::extract::{ApiJson, ApiPath as Path};
use crate::auth::{AuthError, Scope, TokenInfo};

pub(super) fn token_view(info: TokenInfo) -> TokenView {
    TokenView {
        name: info.name,
        scope: info.scope.to_string(),
        missions: info.missions,
        created_at: info.created_at,
        last_used_at: info.last_used_at,
        revoked_at: info.revoked_at,
    }
}

impl From<AuthError> for ApiError {
    fn from(err: AuthError) -> Self {
        match err {
            AuthError::Invalid { field, reason } => ApiError::invalid(field, reason),
            AuthError::Conflict(detail) => {
                ApiError::status(StatusCode::CONFLICT, "conflict", detail)
            }
            AuthError::NotFound(detail) => ApiError::not_found(detail),
            AuthError::Store(e) => ApiError::from(e),
            other => ApiError::internal(other),
        }
    }
}

/// Creates a token; the answer holds its secret, shown this once.
#[utoipa::path(post, path = "/v1/tokens", tag = "tokens", security(("bearer" = ["admin"])), request_body = CreateTokenBody,
    responses((status = 201, description = "Created (the secret is shown once)", body = CreatedToken), Errors, WriteErrors))]
pub async fn create_token(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<CreateTokenBody>,
) -> Result<(StatusCode, Json<CreatedToken>), ApiError> {
    let scope = Scope::parse(&body.scope).ok_or_else(|| {
        ApiError::invalid(
            "scope",
            format!("scope: {:?} is not read, write or admin", body.scope),
        )
    })?;
    let (info, secret) = state
        .tokens
        .create(&body.name, scope, body.missions)
        .await?;
    Ok((
        StatusCode::CREATED,
        Json(CreatedToken {
            token: token_view(info),
            secret,
        }),
    ))
}

/// Lists the tokens (never their secrets), with when each was last used.
#[utoipa::path(get, path = "/v1/tokens", tag = "tokens", security(("bearer" = ["admin"])),
    responses((status = 200, description = "OK", body = TokenList), Errors))]
pub async fn list_tokens(State(state): State<AppState>) -> Result<Json<TokenList>, ApiError> {
    let tokens = state.tokens.list().await?;
    Ok(Json(TokenList {
        tokens: tokens.into_iter().map(token_view).collect(),
    }))
}

/// Revokes a token by name (revoking it again is a no-op).
#[utoipa::path(delete, path = "/v1/tokens/{name}", tag = "tokens", security(("bearer" = ["admin"])), params(("name" = String, Path)),
    responses((status = 204, description = "Revoked"), Errors, WriteErrors))]
pub async fn revoke_token(
    State(state): State<AppState>,
    Path(name): Path<String>,
) -> Result<StatusCode, ApiError> {
    state.tokens.revoke(&name).await?;
    Ok(StatusCode::NO_CONTENT)
}
