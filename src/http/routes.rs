//! Handlers of the `/v1` API. Each parses its input into domain values, calls the service and
//! shapes the answer; none holds SQL or numerics.

use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};

use super::AppState;
use super::dto::*;
use super::error::{ApiError, Errors, WriteErrors};
use super::extract::{ApiJson, ApiPath as Path, ApiQuery, body_rejection, is_json};
use crate::domain::{SpeciesSpec, TrialStatus};
use crate::service::{
    CreateMission, Labelled, Labels, MissionDetail, ModelRequest, TeamRecord, TrialFilter,
    TrialRecord,
};
use crate::strategy::StrategySpec;

type ApiResult<T> = Result<T, ApiError>;

fn species_specs(species: Vec<SpeciesBody>) -> Vec<SpeciesSpec> {
    species
        .into_iter()
        .map(|s| SpeciesSpec {
            name: s.name,
            count: s.count,
            traits: s.traits,
        })
        .collect()
}

fn team_view(record: &TeamRecord) -> TeamView {
    TeamView {
        version: i64::from(record.version),
        first_trial: record.first_trial,
        species: record
            .team
            .species()
            .iter()
            .map(|s| SpeciesBody {
                name: s.name.to_string(),
                count: s.count,
                traits: s.traits.clone(),
            })
            .collect(),
        created_at: record.created_at.clone(),
    }
}

fn mission_view(detail: MissionDetail) -> MissionView {
    let MissionDetail { mission, teams } = detail;
    let teams: Vec<TeamView> = teams.iter().map(team_view).collect();
    let options = serde_json::to_value(&mission.spec.strategy)
        .ok()
        .and_then(|v| v.get("options").cloned())
        .unwrap_or(serde_json::Value::Null);
    MissionView {
        id: mission.id,
        strategy: mission.strategy().to_string(),
        name: mission.name,
        tasks: mission.spec.tasks.iter().map(|t| t.to_string()).collect(),
        traits: mission.spec.traits.iter().map(|t| t.to_string()).collect(),
        strategy_options: options,
        horizon: mission.spec.horizon as i64,
        max_pending: i64::from(mission.spec.max_pending),
        seed: mission.spec.seed,
        constraints: mission.spec.constraints.clone(),
        // The service never returns a mission without a team.
        team: teams.last().cloned().unwrap_or_else(|| TeamView {
            version: 0,
            first_trial: 1,
            species: Vec::new(),
            created_at: String::new(),
        }),
        teams,
        trials_completed: mission.trials_completed,
        best_total: mission.best_total,
        revision: mission.revision,
        created_at: mission.created_at,
        updated_at: mission.updated_at,
    }
}

fn trial_view(labels: &Labels, trial: TrialRecord) -> TrialView {
    let species = labels
        .species
        .get(&trial.team_version)
        .map_or(&[][..], Vec::as_slice);
    let rows = trial.allocation.rows();
    let coalition = labels
        .tasks
        .iter()
        .enumerate()
        .map(|(m, task)| TaskCoalition {
            task: task.clone(),
            robots: species
                .iter()
                .zip(rows.get(m).map_or(&[][..], Vec::as_slice))
                .filter(|(_, n)| **n > 0)
                .map(|(s, n)| (s.clone(), *n))
                .collect(),
            traits: labels
                .traits
                .iter()
                .cloned()
                .zip(trial.aggregate.get(m).into_iter().flatten().copied())
                .collect(),
            predicted_mean: trial.prediction.get(m).map_or(f64::NAN, |p| p.mean),
            predicted_std: trial.prediction.get(m).map_or(f64::NAN, |p| p.std),
            reward: trial.rewards.as_ref().and_then(|r| r.get(m).copied()),
        })
        .collect();
    TrialView {
        number: trial.number,
        status: trial.status.as_str().into(),
        source: trial.source.as_str().into(),
        team_version: i64::from(trial.team_version),
        coalition,
        allocation: rows.to_vec(),
        aggregate: trial.aggregate,
        target: trial.target,
        reason: trial.reason,
        violations: trial.violations,
        rewards: trial.rewards,
        total: trial.total,
        revision: trial.revision,
        created_at: trial.created_at,
        completed_at: trial.completed_at,
    }
}

fn labelled_trial(trial: Labelled<TrialRecord>) -> TrialView {
    trial_view(&trial.labels, trial.value)
}

/// A page size: 100 by default, 1 to 1000.
fn page_limit(limit: Option<i64>) -> ApiResult<i64> {
    let limit = limit.unwrap_or(100);
    if !(1..=1000).contains(&limit) {
        return Err(ApiError::invalid(
            "limit",
            "limit: must be between 1 and 1000",
        ));
    }
    Ok(limit)
}

/// Cuts rows fetched with `limit + 1` to one page; returns the cursor of the next page (the
/// key of the page's last row) when there is one.
fn one_page<T>(rows: &mut Vec<T>, limit: i64, key: impl Fn(&T) -> i64) -> Option<i64> {
    let limit = usize::try_from(limit).unwrap_or(0);
    let more = rows.len() > limit;
    rows.truncate(limit);
    if more { rows.last().map(key) } else { None }
}

/// Rewards given as an array in task order or an object by task name.
fn parse_rewards(value: &serde_json::Value, tasks: &[String]) -> ApiResult<Vec<f64>> {
    let number = |v: &serde_json::Value, field: String| -> ApiResult<f64> {
        let x = v.as_f64().ok_or_else(|| {
            ApiError::invalid(field.clone(), format!("{field}: must be a finite number"))
        })?;
        crate::domain::limits::check_reward(x, &field)
            .map_err(|e| ApiError::invalid(field.clone(), e.to_string()))
    };
    match value {
        serde_json::Value::Array(items) => {
            if items.len() != tasks.len() {
                return Err(ApiError::invalid(
                    "rewards",
                    format!(
                        "rewards: expected {} values (one per task), found {}",
                        tasks.len(),
                        items.len()
                    ),
                ));
            }
            items
                .iter()
                .enumerate()
                .map(|(m, v)| number(v, format!("rewards[{m}]")))
                .collect()
        }
        serde_json::Value::Object(map) => {
            if let Some(unknown) = map.keys().find(|k| !tasks.contains(k)) {
                return Err(ApiError::invalid(
                    format!("rewards.{unknown}"),
                    format!(
                        "rewards.{unknown}: no such task (tasks: {})",
                        tasks.join(", ")
                    ),
                ));
            }
            tasks
                .iter()
                .map(|t| match map.get(t) {
                    Some(v) => number(v, format!("rewards.{t}")),
                    None => Err(ApiError::invalid(
                        format!("rewards.{t}"),
                        format!("rewards.{t}: missing"),
                    )),
                })
                .collect()
        }
        _ => Err(ApiError::invalid(
            "rewards",
            "rewards: must be an array in task order or an object by task name",
        )),
    }
}

/// Creates a mission.
#[utoipa::path(post, path = "/v1/missions", security(("bearer" = ["write"])), tag = "missions", request_body = CreateMissionBody,
    responses((status = 201, description = "Created", body = MissionView), Errors, WriteErrors))]
pub async fn create_mission(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<CreateMissionBody>,
) -> ApiResult<(StatusCode, Json<MissionView>)> {
    let name = body
        .strategy
        .clone()
        .unwrap_or_else(|| StrategySpec::DEFAULT.into());
    if !StrategySpec::NAMES.contains(&name.as_str()) {
        return Err(ApiError::invalid(
            "strategy",
            format!(
                "strategy: unknown strategy {name:?} (known: {})",
                StrategySpec::NAMES.join(", ")
            ),
        ));
    }
    if let Some(options) = &body.strategy_options
        && !options.is_object()
    {
        return Err(ApiError::invalid(
            "strategy_options",
            "strategy_options: must be an object",
        ));
    }
    if name == "random"
        && let Some(options) = &body.strategy_options
        && *options != serde_json::json!({})
    {
        return Err(ApiError::invalid(
            "strategy_options",
            "strategy_options: random takes no options",
        ));
    }
    let options = body.strategy_options.filter(|_| name != "random");
    let tagged = StrategySpec::tagged_with_defaults(&name, options);
    let strategy: StrategySpec = serde_path_to_error::deserialize(tagged).map_err(|e| {
        let path = e.path().to_string();
        let field = format!(
            "strategy_options{}",
            path.strip_prefix("options").unwrap_or("")
        );
        ApiError::invalid(field.clone(), format!("{field}: {}", e.into_inner()))
    })?;
    let horizon = body.horizon.unwrap_or(400);
    let request = CreateMission {
        name: body.name,
        tasks: body.tasks,
        traits: body.traits,
        species: species_specs(body.species),
        strategy,
        horizon,
        // Drawn seeds stay below 2^53 so that every JSON client reads them exactly.
        seed: body.seed.unwrap_or_else(|| rand::random::<u64>() >> 11),
        max_pending: body.max_pending.unwrap_or(1),
        constraints: body.constraints.unwrap_or_default(),
    };
    let detail = state.missions.create(request).await?;
    Ok((StatusCode::CREATED, Json(mission_view(detail))))
}

/// Lists missions in id order, paged by `after`.
#[utoipa::path(get, path = "/v1/missions", security(("bearer" = ["read"])), tag = "missions", params(MissionQuery),
    responses((status = 200, description = "OK", body = MissionList), Errors))]
pub async fn list_missions(
    State(state): State<AppState>,
    who: Option<axum::Extension<crate::auth::Principal>>,
    ApiQuery(query): ApiQuery<MissionQuery>,
) -> ApiResult<Json<MissionList>> {
    let granted_to = who.and_then(|w| w.0.limited_token());
    let limit = page_limit(query.limit)?;
    let after = query.after.unwrap_or(0);
    if after < 0 {
        return Err(ApiError::invalid("after", "after: must be at least 0"));
    }
    let mut rows = state
        .missions
        .missions(after, limit + 1, granted_to)
        .await?;
    let next_after = one_page(&mut rows, limit, |r| r.mission.id);
    let missions = rows
        .into_iter()
        .map(|listing| MissionSummary {
            id: listing.mission.id,
            strategy: listing.mission.strategy().to_string(),
            name: listing.mission.name,
            robots: listing.robots,
            horizon: listing.mission.spec.horizon as i64,
            trials_completed: listing.mission.trials_completed,
            best_total: listing.mission.best_total,
            revision: listing.mission.revision,
            updated_at: listing.mission.updated_at,
        })
        .collect();
    Ok(Json(MissionList {
        missions,
        next_after,
    }))
}

/// One mission.
#[utoipa::path(get, path = "/v1/missions/{id}", security(("bearer" = ["read"])), tag = "missions", params(("id" = i64, Path)),
    responses((status = 200, description = "OK", body = MissionView), Errors))]
pub async fn get_mission(
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<MissionView>> {
    Ok(Json(mission_view(state.missions.mission(id).await?)))
}

/// Deletes a mission and everything it recorded.
#[utoipa::path(delete, path = "/v1/missions/{id}", security(("bearer" = ["write"])), tag = "missions", params(("id" = i64, Path)),
    responses((status = 204, description = "Deleted"), Errors, WriteErrors))]
pub async fn delete_mission(
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<StatusCode> {
    state.missions.delete(id).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// Asks for the next coalition (empty body), or records an externally chosen trial
/// (`allocation` and `rewards`). While `max_pending` trials are pending, asking returns the
/// oldest of them (200) instead of a new one (201).
#[utoipa::path(post, path = "/v1/missions/{id}/trials", security(("bearer" = ["write"])), tag = "trials", params(("id" = i64, Path)),
    request_body(content = Option<TrialRequest>, description = "Empty to ask; allocation + rewards to record"),
    responses((status = 201, description = "A new trial", body = TrialView), (status = 200, description = "The pending trial, again", body = TrialView), Errors, WriteErrors))]
pub async fn post_trial(
    State(state): State<AppState>,
    Path(id): Path<i64>,
    ApiJson(body): ApiJson<TrialRequest>,
) -> ApiResult<(StatusCode, Json<TrialView>)> {
    match (body.allocation, body.rewards) {
        (None, None) => {
            let (trial, created) = state.missions.ask(id).await?;
            let status = if created {
                StatusCode::CREATED
            } else {
                StatusCode::OK
            };
            Ok((status, Json(labelled_trial(trial))))
        }
        (Some(allocation), Some(rewards)) => {
            let tasks = state.missions.task_names(id).await?;
            let rewards = parse_rewards(&rewards, &tasks)?;
            let trial = state.missions.external(id, allocation, rewards).await?;
            Ok((StatusCode::CREATED, Json(labelled_trial(trial))))
        }
        (Some(_), None) => Err(ApiError::invalid(
            "rewards",
            "rewards: required with allocation",
        )),
        (None, Some(_)) => Err(ApiError::invalid(
            "allocation",
            "allocation: required with rewards",
        )),
    }
}

/// Lists trials (paged by `after`, filtered by `status` or `since_revision`); CSV with
/// `Accept: text/csv`.
#[utoipa::path(get, path = "/v1/missions/{id}/trials", security(("bearer" = ["read"])), tag = "trials", params(("id" = i64, Path), TrialQuery),
    responses((status = 200, description = "OK", body = TrialPage, content_type = "application/json"), (status = 200, description = "CSV export", content_type = "text/csv"), Errors))]
pub async fn list_trials(
    State(state): State<AppState>,
    Path(id): Path<i64>,
    headers: HeaderMap,
    ApiQuery(query): ApiQuery<TrialQuery>,
) -> ApiResult<Response> {
    let status = match query.status.as_deref() {
        None => None,
        Some(text) => Some(TrialStatus::parse(text).ok_or_else(|| {
            ApiError::invalid("status", "status: must be pending, completed or abandoned")
        })?),
    };
    let limit = page_limit(query.limit)?;
    let csv = headers
        .get(header::ACCEPT)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.contains("text/csv"));
    let filter = TrialFilter {
        status,
        after: query.after,
        since_revision: query.since_revision,
        limit: if csv { i64::MAX } else { limit + 1 },
    };
    let Labelled { labels, value } = state.missions.trials(id, &filter).await?;
    let mut rows = value.trials;
    if csv {
        return csv_export(&labels, rows);
    }
    let next_after = one_page(&mut rows, limit, |r| r.number);
    let trials = rows.into_iter().map(|r| trial_view(&labels, r)).collect();
    Ok(Json(TrialPage {
        trials,
        next_after,
        revision: value.revision,
    })
    .into_response())
}

fn csv_export(labels: &Labels, rows: Vec<TrialRecord>) -> ApiResult<Response> {
    let mut out = csv::Writer::from_writer(Vec::new());
    let mut header_row = vec!["number", "status", "source", "team_version", "allocation"]
        .into_iter()
        .map(String::from)
        .collect::<Vec<_>>();
    header_row.extend(labels.tasks.iter().map(|t| format!("reward_{t}")));
    header_row.extend(["total", "created_at", "completed_at"].map(String::from));
    out.write_record(&header_row).map_err(ApiError::internal)?;
    for row in rows {
        let mut record = vec![
            row.number.to_string(),
            row.status.as_str().to_string(),
            row.source.as_str().to_string(),
            row.team_version.to_string(),
            serde_json::to_string(row.allocation.rows()).map_err(ApiError::internal)?,
        ];
        for m in 0..labels.tasks.len() {
            record.push(
                row.rewards
                    .as_ref()
                    .and_then(|r| r.get(m))
                    .map_or(String::new(), |r| r.to_string()),
            );
        }
        record.push(row.total.map_or(String::new(), |t| t.to_string()));
        record.push(row.created_at);
        record.push(row.completed_at.unwrap_or_default());
        out.write_record(&record).map_err(ApiError::internal)?;
    }
    let body = out
        .into_inner()
        .map_err(|e| ApiError::internal(e.into_error()))?;
    Ok(([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], body).into_response())
}

/// One trial.
#[utoipa::path(get, path = "/v1/missions/{id}/trials/{number}", security(("bearer" = ["read"])), tag = "trials", params(("id" = i64, Path), ("number" = i64, Path)),
    responses((status = 200, description = "OK", body = TrialView), Errors))]
pub async fn get_trial(
    State(state): State<AppState>,
    Path((id, number)): Path<(i64, i64)>,
) -> ApiResult<Json<TrialView>> {
    Ok(Json(labelled_trial(
        state.missions.trial(id, number).await?,
    )))
}

/// Posts the observed reward of every task of a pending trial. The same rewards again are a
/// no-op; other rewards for a completed trial are a conflict.
#[utoipa::path(post, path = "/v1/missions/{id}/trials/{number}/observations", security(("bearer" = ["write"])), tag = "trials",
    params(("id" = i64, Path), ("number" = i64, Path)), request_body = ObservationBody,
    responses((status = 200, description = "OK", body = TrialView), Errors, WriteErrors))]
pub async fn observe(
    State(state): State<AppState>,
    Path((id, number)): Path<(i64, i64)>,
    ApiJson(body): ApiJson<ObservationBody>,
) -> ApiResult<Json<TrialView>> {
    let tasks = state.missions.task_names(id).await?;
    let rewards = parse_rewards(&body.rewards, &tasks)?;
    let (trial, _) = state.missions.observe(id, number, rewards).await?;
    Ok(Json(labelled_trial(trial)))
}

/// Abandons a pending trial: its robots are released and it will never be observed.
#[utoipa::path(post, path = "/v1/missions/{id}/trials/{number}/abandon", security(("bearer" = ["write"])), tag = "trials",
    params(("id" = i64, Path), ("number" = i64, Path)),
    responses((status = 200, description = "OK", body = TrialView), Errors, WriteErrors))]
pub async fn abandon(
    State(state): State<AppState>,
    Path((id, number)): Path<(i64, i64)>,
) -> ApiResult<Json<TrialView>> {
    Ok(Json(labelled_trial(
        state.missions.abandon(id, number).await?,
    )))
}

/// Replaces the team composition (counts, species added or removed; same traits). The
/// trait-reward maps carry over.
#[utoipa::path(put, path = "/v1/missions/{id}/team", security(("bearer" = ["write"])), tag = "missions", params(("id" = i64, Path)), request_body = TeamBody,
    responses((status = 200, description = "OK", body = MissionView), Errors, WriteErrors))]
pub async fn put_team(
    State(state): State<AppState>,
    Path(id): Path<i64>,
    ApiJson(body): ApiJson<TeamBody>,
) -> ApiResult<Json<MissionView>> {
    let detail = state
        .missions
        .set_team(id, species_specs(body.species), body.constraints)
        .await?;
    Ok(Json(mission_view(detail)))
}

/// The trait-reward maps: posterior mean and std at given trait points, and the allocation the
/// model believes best now.
#[utoipa::path(get, path = "/v1/missions/{id}/model", security(("bearer" = ["read"])), tag = "missions", params(("id" = i64, Path), ModelQuery),
    responses((status = 200, description = "OK", body = ModelView), Errors))]
pub async fn get_model(
    State(state): State<AppState>,
    Path(id): Path<i64>,
    ApiQuery(query): ApiQuery<ModelQuery>,
) -> ApiResult<Json<ModelView>> {
    let normalised = match query.space.as_deref() {
        None | Some("raw") => false,
        Some("normalised" | "normalized") => true,
        Some(other) => {
            return Err(ApiError::invalid(
                "space",
                format!("space: {other:?} is not raw or normalised"),
            ));
        }
    };
    let points: Vec<Vec<f64>> = match &query.points {
        Some(text) if text.len() > 1 << 20 => {
            return Err(ApiError::invalid("points", "points: longer than 1 MiB"));
        }
        None => Vec::new(),
        Some(text) => serde_json::from_str(text).map_err(|e| {
            ApiError::invalid(
                "points",
                format!("points: not a JSON array of arrays of numbers: {e}"),
            )
        })?,
    };
    let report = state
        .missions
        .model(
            id,
            ModelRequest {
                points,
                normalised,
                task: query.task,
            },
        )
        .await?;
    let view = ModelView {
        traits: report.traits.clone(),
        tasks: report
            .tasks
            .iter()
            .map(|t| TaskModel {
                task: t.task.clone(),
                observations: t.observations,
                signal_variance: t.signal_variance,
                length_scales: t.length_scales.clone(),
                noise_variance: t.noise_variance,
                mean: t.mean.clone(),
                std: t.std.clone(),
            })
            .collect(),
        best_allocation: Some(report.best.1.clone()),
        best_predicted_total: Some(report.best.0),
    };
    Ok(Json(view))
}

fn demo_spec(body: DemonstrationBody) -> crate::domain::DemonstrationSpec {
    crate::domain::DemonstrationSpec {
        traits: body.traits,
        species: species_specs(body.species),
        allocation: body.allocation,
        rewards: body.rewards,
    }
}

fn demo_body(spec: crate::domain::DemonstrationSpec) -> DemonstrationBody {
    DemonstrationBody {
        traits: spec.traits,
        species: spec
            .species
            .into_iter()
            .map(|s| SpeciesBody {
                name: s.name,
                count: s.count,
                traits: s.traits,
            })
            .collect(),
        allocation: spec.allocation,
        rewards: spec.rewards,
    }
}

/// Uploads demonstrations: one JSON object, a JSON array of them, or CSV (`text/csv`; named
/// columns `x.<task>.<species>`, `q.<species>.<trait>`, `reward.<task>`, or the reference
/// layout `X_sp{s}_task{m}`, `Q_trait{u}_sp{s}`, `score{m}`). A bad row or item rejects the whole
/// upload; demonstrations already stored are recognised and not counted twice.
#[utoipa::path(post, path = "/v1/missions/{id}/demonstrations", security(("bearer" = ["write"])), tag = "demonstrations", params(("id" = i64, Path)),
    request_body(content = DemonstrationBody, description = "A demonstration, an array of them, or a CSV body with Content-Type text/csv"),
    responses((status = 201, description = "Stored", body = DemonstrationUploadResult), Errors, WriteErrors))]
pub async fn upload_demonstrations(
    State(state): State<AppState>,
    Path(id): Path<i64>,
    headers: HeaderMap,
    body: Result<axum::body::Bytes, axum::extract::rejection::BytesRejection>,
) -> ApiResult<(StatusCode, Json<DemonstrationUploadResult>)> {
    let body = body.map_err(body_rejection)?;
    let content_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    let specs = if content_type.starts_with("text/csv") {
        let labels = state.missions.labels(id).await?;
        let text = std::str::from_utf8(&body)
            .map_err(|_| ApiError::malformed("the CSV body is not UTF-8", None))?;
        let tasks =
            crate::domain::unique_names(&labels.tasks, "tasks").map_err(ApiError::internal)?;
        let traits =
            crate::domain::unique_names(&labels.traits, "traits").map_err(ApiError::internal)?;
        crate::domain::parse_demonstrations_csv(text, &tasks, &traits)
            .map_err(|e| ApiError::invalid(e.field().to_string(), e.to_string()))?
    } else if is_json(&content_type) {
        let value: serde_json::Value = serde_json::from_slice(&body)
            .map_err(|e| ApiError::malformed(format!("invalid JSON body: {e}"), None))?;
        let items = match value {
            serde_json::Value::Array(items) => items,
            other => vec![other],
        };
        items
            .into_iter()
            .enumerate()
            .map(|(i, item)| {
                serde_path_to_error::deserialize::<_, DemonstrationBody>(item)
                    .map(demo_spec)
                    .map_err(|e| {
                        let path = e.path().to_string();
                        let field = if path == "." {
                            format!("demonstrations[{i}]")
                        } else {
                            format!("demonstrations[{i}].{path}")
                        };
                        ApiError::invalid(field.clone(), format!("{field}: {}", e.into_inner()))
                    })
            })
            .collect::<ApiResult<Vec<_>>>()?
    } else {
        return Err(ApiError::status(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported-media-type",
            if content_type.is_empty() {
                "Content-Type is missing: send application/json or text/csv".to_string()
            } else {
                format!("Content-Type must be application/json or text/csv, not {content_type:?}")
            },
        ));
    };
    if specs.is_empty() {
        return Err(ApiError::invalid(
            "demonstrations",
            "demonstrations: the upload is empty",
        ));
    }
    let uploaded = state.missions.add_demonstrations(id, specs).await?;
    Ok((
        StatusCode::CREATED,
        Json(DemonstrationUploadResult {
            added: uploaded.added,
            duplicates: uploaded.duplicates,
            total: uploaded.total,
        }),
    ))
}

/// Lists a mission's demonstrations.
#[utoipa::path(get, path = "/v1/missions/{id}/demonstrations", security(("bearer" = ["read"])), tag = "demonstrations", params(("id" = i64, Path)),
    responses((status = 200, description = "OK", body = DemonstrationList), Errors))]
pub async fn list_demonstrations(
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<DemonstrationList>> {
    let demonstrations = state
        .missions
        .demonstrations(id)
        .await?
        .into_iter()
        .map(|r| StoredDemonstration {
            id: r.id,
            created_at: r.created_at,
            demonstration: demo_body(r.spec),
        })
        .collect();
    Ok(Json(DemonstrationList { demonstrations }))
}

/// Deletes every demonstration of a mission; the maps are rebuilt without them.
#[utoipa::path(delete, path = "/v1/missions/{id}/demonstrations", security(("bearer" = ["write"])), tag = "demonstrations", params(("id" = i64, Path)),
    responses((status = 204, description = "Deleted"), Errors, WriteErrors))]
pub async fn delete_demonstrations(
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<StatusCode> {
    state.missions.delete_demonstrations(id, None).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// Deletes one demonstration; the maps are rebuilt without it.
#[utoipa::path(delete, path = "/v1/missions/{id}/demonstrations/{demonstration}", security(("bearer" = ["write"])), tag = "demonstrations",
    params(("id" = i64, Path), ("demonstration" = i64, Path)),
    responses((status = 204, description = "Deleted"), Errors, WriteErrors))]
pub async fn delete_demonstration(
    State(state): State<AppState>,
    Path((id, demonstration)): Path<(i64, i64)>,
) -> ApiResult<StatusCode> {
    state
        .missions
        .delete_demonstrations(id, Some(demonstration))
        .await?;
    Ok(StatusCode::NO_CONTENT)
}
