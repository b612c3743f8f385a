//! A picture of one episode: one panel per task with the arena, the task's regions (water and
//! fire points; debris and drop-off points — the same rectangles), every robot's path coloured
//! by species from a hollow start marker to a filled end marker, the points each shuttling
//! robot visits, and for coverage the sensing discs at the end.
//!
//! It only draws what a [`TaskTrace`] holds; it never simulates.

use plotters::prelude::*;

use super::geometry::{ARENA, Rect};
use super::shuttle::{FIRE_REGION, START_REGION, WATER_REGION};
use super::{EnvError, Task, TaskTrace};

/// Species colours, in species order (then again).
const COLOURS: [RGBColor; 6] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

fn colour(species: usize) -> RGBColor {
    COLOURS[species % COLOURS.len()]
}

fn draw_error<E: std::fmt::Debug>(e: E) -> EnvError {
    EnvError::Draw(format!("{e:?}"))
}

/// The SVG text of the episode `traces` (as [`super::Emergency::traced_episode`] returns),
/// species named by `species_names`, under `title`.
pub fn svg(
    traces: &[TaskTrace],
    species_names: &[String],
    title: &str,
) -> Result<String, EnvError> {
    let mut text = String::new();
    {
        let panel = (480u32, 330u32);
        let root = SVGBackend::with_string(
            &mut text,
            (panel.0 * traces.len().max(1) as u32, panel.1 + 60),
        )
        .into_drawing_area();
        root.fill(&WHITE).map_err(draw_error)?;
        let (head, body) = root.split_vertically(60);
        head.draw(&Text::new(title.to_string(), (10, 8), ("sans-serif", 18)))
            .map_err(draw_error)?;
        // The species legend.
        let mut x = 10;
        for (s, name) in species_names.iter().enumerate() {
            head.draw(&Rectangle::new([(x, 36), (x + 12, 48)], colour(s).filled()))
                .map_err(draw_error)?;
            head.draw(&Text::new(
                format!("species {name}"),
                (x + 16, 35),
                ("sans-serif", 14),
            ))
            .map_err(draw_error)?;
            x += 110;
        }
        let panels = body.split_evenly((1, traces.len().max(1)));
        for (area, trace) in panels.iter().zip(traces) {
            draw_task(area, trace)?;
        }
        root.present().map_err(draw_error)?;
    }
    Ok(text)
}

fn draw_task<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    trace: &TaskTrace,
) -> Result<(), EnvError>
where
    DB::ErrorType: 'static,
{
    let caption = format!(
        "{}: {} robot{}, reward {:.3}",
        trace.task.name(),
        trace.species.len(),
        if trace.species.len() == 1 { "" } else { "s" },
        trace.reward
    );
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 15))
        .margin(8)
        .x_label_area_size(22)
        .y_label_area_size(30)
        .build_cartesian_2d(ARENA.x_min..ARENA.x_max, ARENA.y_min..ARENA.y_max)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(5)
        .y_labels(5)
        .draw()
        .map_err(draw_error)?;
    let region = |rect: &Rect, fill: RGBColor| {
        Rectangle::new(
            [(rect.x_min, rect.y_min), (rect.x_max, rect.y_max)],
            fill.mix(0.25).filled(),
        )
    };
    // Shuttling tasks: their two regions (goal and return points) and the start region.
    let regions = match trace.task {
        Task::Fire => Some([
            ("fire", RGBColor(230, 80, 30)),
            ("water", RGBColor(40, 120, 220)),
        ]),
        Task::Debris => Some([
            ("debris", RGBColor(140, 100, 60)),
            ("drop-off", RGBColor(120, 120, 120)),
        ]),
        Task::Coverage => None,
    };
    if let Some([(goal, goal_fill), (back, back_fill)]) = regions {
        chart
            .draw_series([
                region(&FIRE_REGION, goal_fill),
                region(&WATER_REGION, back_fill),
                region(&START_REGION, RGBColor(200, 200, 200)),
            ])
            .map_err(draw_error)?;
        label(&mut chart, &FIRE_REGION, goal)?;
        label(&mut chart, &WATER_REGION, back)?;
    }
    for (k, disc) in trace.discs.iter().enumerate() {
        let (x, y) = (disc.centre.x, disc.centre.y);
        let c = colour(trace.species.get(k).copied().unwrap_or(0));
        // A polygon keeps the disc round whatever the panel's aspect ratio.
        let outline: Vec<(f64, f64)> = (0..64)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / 64.0;
                (x + disc.radius * a.cos(), y + disc.radius * a.sin())
            })
            .map(|(px, py)| {
                (
                    px.clamp(ARENA.x_min, ARENA.x_max),
                    py.clamp(ARENA.y_min, ARENA.y_max),
                )
            })
            .collect();
        chart
            .draw_series([Polygon::new(outline, c.mix(0.18).filled())])
            .map_err(draw_error)?;
    }
    for (k, path) in trace.paths.iter().enumerate() {
        let c = colour(trace.species.get(k).copied().unwrap_or(0));
        chart
            .draw_series([PathElement::new(
                path.iter().map(|p| (p.x, p.y)).collect::<Vec<_>>(),
                c.stroke_width(1),
            )])
            .map_err(draw_error)?;
        if let (Some(first), Some(last)) = (path.first(), path.last()) {
            chart
                .draw_series([Circle::new((first.x, first.y), 3, c.stroke_width(1))])
                .map_err(draw_error)?;
            chart
                .draw_series([Circle::new((last.x, last.y), 3, c.filled())])
                .map_err(draw_error)?;
        }
        if let Some(goals) = trace.goals.get(k) {
            for g in goals {
                chart
                    .draw_series([Cross::new((g.x, g.y), 3, c.stroke_width(1))])
                    .map_err(draw_error)?;
            }
        }
    }
    Ok(())
}

fn label<DB: DrawingBackend>(
    chart: &mut ChartContext<
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    rect: &Rect,
    text: &str,
) -> Result<(), EnvError>
where
    DB::ErrorType: 'static,
{
    chart
        .draw_series([Text::new(
            text.to_string(),
            (rect.x_min, rect.y_max + 0.08),
            ("sans-serif", 12),
        )])
        .map_err(draw_error)?;
    Ok(())
}
