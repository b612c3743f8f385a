//! Request and response bodies of the `/v1` API, with their OpenAPI schemas and examples.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::domain::ConstraintsSpec;
use utoipa::{IntoParams, ToSchema};

/// A number with a range, for the schema only (`minimum`/`maximum` on array items).
fn ranged(
    description: &str,
    minimum: f64,
    maximum: f64,
) -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
    use utoipa::openapi::schema::{KnownFormat, ObjectBuilder, SchemaFormat, Type};
    ObjectBuilder::new()
        .schema_type(Type::Number)
        .format(Some(SchemaFormat::KnownFormat(KnownFormat::Double)))
        .minimum(Some(minimum))
        .maximum(Some(maximum))
        .description(Some(description))
        .into()
}

/// A trait value of one robot (schema only): 0, or between 1e-9 and 1e12.
pub struct TraitValue;

impl utoipa::PartialSchema for TraitValue {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        ranged(
            "A trait value of one robot: 0, or between 1e-9 and 1e12.",
            0.0,
            crate::domain::limits::MAX_TRAIT,
        )
    }
}

impl ToSchema for TraitValue {}

/// Per-task rewards (schema only): an array in task order, or an object by task name; each
/// between -1e15 and 1e15.
pub struct Rewards;

impl utoipa::PartialSchema for Rewards {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{ArrayBuilder, ObjectBuilder, OneOfBuilder};
        let max = crate::domain::limits::MAX_REWARD;
        let reward = || ranged("A task's reward.", -max, max);
        OneOfBuilder::new()
            .item(ArrayBuilder::new().items(reward()))
            .item(ObjectBuilder::new().additional_properties(Some(reward())))
            .description(Some(
                "Per task: an array in task order, or an object by task name.",
            ))
            .into()
    }
}

impl ToSchema for Rewards {}

/// A task reward (schema only): between -1e15 and 1e15, in any unit.
pub struct Reward;

impl utoipa::PartialSchema for Reward {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        let max = crate::domain::limits::MAX_REWARD;
        ranged(
            "A task reward, in any unit: between -1e15 and 1e15.",
            -max,
            max,
        )
    }
}

impl ToSchema for Reward {}

/// A species of robot: how many, and each robot's trait values (in the mission's trait order).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SpeciesBody {
    /// 1 to 128 printable characters.
    #[schema(example = "drone", min_length = 1, max_length = 128)]
    pub name: String,
    /// At most 1,000,000 robots.
    #[schema(example = 3, minimum = 0, maximum = 1000000)]
    pub count: u32,
    /// One per trait: 0, or between 1e-9 and 1e12.
    #[schema(example = json!([30.0, 400.0, 40.0]), value_type = Vec<TraitValue>, max_items = 64)]
    pub traits: Vec<f64>,
}

/// `POST /v1/missions`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({
    "name": "flood-response",
    "tasks": ["search", "debris", "supply"],
    "traits": ["speed", "payload", "battery"],
    "species": [
        {"name": "drone", "count": 4, "traits": [30.0, 40.0, 30.0]},
        {"name": "rover", "count": 3, "traits": [10.0, 400.0, 50.0]}
    ],
    "strategy": "cmtab",
    "horizon": 100,
    "seed": 7
}))]
pub struct CreateMissionBody {
    /// 1 to 128 printable characters.
    #[schema(min_length = 1, max_length = 128)]
    pub name: String,
    /// Names of the concurrent tasks (1 to 256).
    #[schema(min_items = 1, max_items = 256)]
    pub tasks: Vec<String>,
    /// Names of the traits, in the order of every species' `traits` (1 to 64).
    #[schema(min_items = 1, max_items = 64)]
    pub traits: Vec<String>,
    /// 1 to 256 species.
    #[schema(min_items = 1, max_items = 256)]
    pub species: Vec<SpeciesBody>,
    /// `allocation-ucb` (default), `cmtab`, `fd`, `ia`, `us` or `random`.
    #[serde(default)]
    pub strategy: Option<String>,
    /// The strategy's options (every constant of it; see the README). Omitted: defaults.
    #[serde(default)]
    #[schema(value_type = Option<Object>)]
    pub strategy_options: Option<serde_json::Value>,
    /// Planned number of trials (default 400, 1 to 1,000,000); drives the strategy's schedules.
    #[serde(default)]
    #[schema(minimum = 1, maximum = 1000000)]
    pub horizon: Option<usize>,
    /// Seed of every random choice (default: drawn once and stored).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Trials that may be pending at once (default 1, at most 1000); their robots are reserved.
    #[serde(default)]
    #[schema(minimum = 1, maximum = 1000)]
    pub max_pending: Option<u32>,
    /// Rules every suggestion satisfies. `tasks`: by task name, `min_robots`, `max_robots`,
    /// `species` (by species name: `min`, `max`; `max` 0 = never on that task) and `min_traits`
    /// (by trait name: the least raw aggregate the task needs); `deploy_all`: no robot idle.
    /// Refused (400) when a name is unknown, a minimum is above its maximum, or no allocation of
    /// the team satisfies the rules together (the error names the rules in conflict). On a team
    /// too large to enumerate, the rules are an integer program; also refused when tasks times
    /// species exceed 4096, or when its search neither finds an allowed allocation nor proves
    /// there is none within 5,000 relaxations.
    #[serde(default)]
    #[schema(value_type = Option<Object>, example = json!({"tasks": {"debris": {"min_robots": 2, "max_robots": 6, "species": {"drone": {"max": 0}, "rover": {"min": 1}}, "min_traits": {"payload": 500}}}, "deploy_all": false}))]
    pub constraints: Option<ConstraintsSpec>,
}

/// A team composition.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TeamView {
    pub version: i64,
    /// Number of the first trial run with this team.
    pub first_trial: i64,
    pub species: Vec<SpeciesBody>,
    pub created_at: String,
}

/// A mission.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct MissionView {
    pub id: i64,
    pub name: String,
    pub tasks: Vec<String>,
    pub traits: Vec<String>,
    pub strategy: String,
    #[schema(value_type = Object)]
    pub strategy_options: serde_json::Value,
    pub horizon: i64,
    pub max_pending: i64,
    pub seed: u64,
    /// The rules every suggestion satisfies (absent: none).
    #[serde(default, skip_serializing_if = "ConstraintsSpec::is_empty")]
    #[schema(value_type = Option<Object>)]
    pub constraints: ConstraintsSpec,
    pub team: TeamView,
    /// Every team the mission has had, oldest first.
    pub teams: Vec<TeamView>,
    pub trials_completed: i64,
    pub best_total: Option<f64>,
    /// Bumped by every change to the mission; pass it as `since_revision` to poll cheaply.
    pub revision: i64,
    pub created_at: String,
    pub updated_at: String,
}

/// One line of the mission list.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct MissionSummary {
    pub id: i64,
    pub name: String,
    pub strategy: String,
    pub robots: u64,
    pub horizon: i64,
    pub trials_completed: i64,
    pub best_total: Option<f64>,
    pub revision: i64,
    pub updated_at: String,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct MissionList {
    pub missions: Vec<MissionSummary>,
    /// Pass as `after` for the next page; absent on the last page.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub next_after: Option<i64>,
}

#[derive(Debug, Clone, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct MissionQuery {
    /// Only missions with an id above this (a cursor).
    #[param(minimum = 0)]
    pub after: Option<i64>,
    /// At most this many (default 100, at most 1000).
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<i64>,
}

/// Robots of one task, by species name.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TaskCoalition {
    pub task: String,
    #[schema(value_type = Object, example = json!({"drone": 2, "rover": 1}))]
    pub robots: BTreeMap<String, u32>,
    /// Trait aggregate of the coalition, by trait name (raw units).
    #[schema(value_type = Object)]
    pub traits: BTreeMap<String, f64>,
    /// The model's prediction of this task's reward when the trial was proposed.
    pub predicted_mean: f64,
    pub predicted_std: f64,
    /// The observed reward, once completed.
    pub reward: Option<f64>,
}

/// A trial: a coalition deployed (or to deploy) and what it earned.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TrialView {
    pub number: i64,
    /// `pending`, `completed` or `abandoned`.
    pub status: String,
    /// `suggested` by the service or `external` (chosen by the caller).
    pub source: String,
    pub team_version: i64,
    pub coalition: Vec<TaskCoalition>,
    /// The allocation as a matrix: rows = tasks, columns = species of the trial's team.
    pub allocation: Vec<Vec<u32>>,
    /// Trait aggregates: rows = tasks, columns = traits (raw units).
    pub aggregate: Vec<Vec<f64>>,
    /// The normalised target the strategy projected, if it had one.
    pub target: Option<Vec<Vec<f64>>>,
    pub reason: String,
    /// The mission's rules this trial's allocation breaks (by path, e.g.
    /// `constraints.tasks.debris.min_robots`), as checked when it was recorded: only an
    /// external trial can break them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub violations: Vec<String>,
    pub rewards: Option<Vec<f64>>,
    pub total: Option<f64>,
    pub revision: i64,
    pub created_at: String,
    pub completed_at: Option<String>,
}

/// `POST /v1/missions/{id}/trials`: empty (or `{}`) to ask for the next coalition; with
/// `allocation` and `rewards` to record a trial chosen outside the service.
#[derive(Debug, Clone, Default, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({}))]
pub struct TrialRequest {
    /// Rows = tasks, columns = species.
    #[serde(default)]
    pub allocation: Option<Vec<Vec<u32>>>,
    /// Per task, in task order or by task name; each between -1e15 and 1e15.
    #[serde(default)]
    #[schema(value_type = Option<Rewards>)]
    pub rewards: Option<serde_json::Value>,
}

/// `POST /v1/missions/{id}/trials/{number}/observations`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"rewards": {"search": 12.5, "debris": 8.0, "supply": 3.25}}))]
pub struct ObservationBody {
    /// The observed reward of every task: an array in task order, or an object by task name;
    /// each between -1e15 and 1e15.
    #[schema(value_type = Rewards)]
    pub rewards: serde_json::Value,
}

/// `PUT /v1/missions/{id}/team`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"species": [
    {"name": "drone", "count": 2, "traits": [30.0, 40.0, 30.0]},
    {"name": "rover", "count": 5, "traits": [10.0, 400.0, 50.0]}
]}))]
pub struct TeamBody {
    pub species: Vec<SpeciesBody>,
    /// New rules with the new team (as at creation); omitted: the mission's rules, which must
    /// still resolve and admit an allocation with the new team.
    #[serde(default)]
    #[schema(value_type = Option<Object>)]
    pub constraints: Option<ConstraintsSpec>,
}

/// A page of trials.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TrialPage {
    pub trials: Vec<TrialView>,
    /// Pass as `after` for the next page; absent on the last page.
    pub next_after: Option<i64>,
    /// The mission's revision when the page was read.
    pub revision: i64,
}

#[derive(Debug, Clone, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct TrialQuery {
    /// `pending`, `completed` or `abandoned`.
    pub status: Option<String>,
    /// Only trials numbered above this (a cursor).
    pub after: Option<i64>,
    /// Only trials changed after this mission revision (for polling).
    pub since_revision: Option<i64>,
    /// At most this many (default 100, at most 1000).
    pub limit: Option<i64>,
}

#[derive(Debug, Clone, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ModelQuery {
    /// JSON array of trait points, e.g. `[[60,800,80]]`, in raw units (or normalised, see
    /// `space`); each point is predicted for every task (or only `task`).
    pub points: Option<String>,
    /// `raw` (default) or `normalised`.
    pub space: Option<String>,
    pub task: Option<String>,
}

/// The posterior of one task's trait-reward map.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TaskModel {
    pub task: String,
    pub observations: usize,
    pub signal_variance: f64,
    pub length_scales: Vec<f64>,
    pub noise_variance: f64,
    /// Mean and std at each requested point (normalised trait space underneath).
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

/// What the model believes now.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ModelView {
    /// The traits the maps are over (those some robot has), in order.
    pub traits: Vec<String>,
    pub tasks: Vec<TaskModel>,
    /// The allocation with the highest predicted total (sum of posterior means): exact when a
    /// task's species box has at most 20,000 rows, else a local optimum by robot transfers.
    pub best_allocation: Option<Vec<Vec<u32>>>,
    pub best_predicted_total: Option<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Health {
    #[schema(example = "ok")]
    pub status: String,
    pub version: String,
}

/// A demonstration: a past trial of a team (possibly not the mission's), with the reward of
/// every task. Its team is matched to the mission by trait name.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({
    "traits": ["speed", "payload", "battery"],
    "species": [
        {"name": "old-drone", "count": 5, "traits": [28.0, 35.0, 32.0]},
        {"name": "old-rover", "count": 2, "traits": [12.0, 380.0, 45.0]}
    ],
    "allocation": [[2, 0], [1, 1], [1, 1]],
    "rewards": [4.5, 7.0, 6.25]
}))]
pub struct DemonstrationBody {
    /// Trait names of the demonstration's team, in the order of its species' `traits`.
    pub traits: Vec<String>,
    pub species: Vec<SpeciesBody>,
    /// Rows = the mission's tasks in order, columns = the demonstration's species.
    pub allocation: Vec<Vec<u32>>,
    /// The observed reward of every task.
    #[schema(value_type = Vec<Reward>)]
    pub rewards: Vec<f64>,
}

/// What an upload did.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct DemonstrationUploadResult {
    pub added: usize,
    /// Demonstrations of the upload already stored (or repeated in it), not counted again.
    pub duplicates: usize,
    /// Demonstrations the mission now has.
    pub total: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct StoredDemonstration {
    pub id: i64,
    pub created_at: String,
    pub demonstration: DemonstrationBody,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct DemonstrationList {
    pub demonstrations: Vec<StoredDemonstration>,
}

/// `POST /v1/tokens`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"name": "wall-screen", "scope": "read", "missions": [1]}))]
pub struct CreateTokenBody {
    /// 1 to 128 printable characters, unique (revoked tokens keep their names).
    #[schema(min_length = 1, max_length = 128)]
    pub name: String,
    /// `read`, `write` or `admin`.
    pub scope: String,
    /// The missions the token is limited to (omitted: every mission).
    #[serde(default)]
    pub missions: Option<Vec<i64>>,
}

/// A token (never its secret).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TokenView {
    pub name: String,
    pub scope: String,
    /// The missions it is limited to; absent: every mission.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub missions: Option<Vec<i64>>,
    pub created_at: String,
    /// When it was last used (written at most once a minute).
    pub last_used_at: Option<String>,
    pub revoked_at: Option<String>,
}

/// A token just created, with its secret: shown once, never again.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct CreatedToken {
    pub token: TokenView,
    /// Send it as `Authorization: Bearer <secret>`.
    pub secret: String,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TokenList {
    pub tokens: Vec<TokenView>,
}
