//! The web UI's calibration view (`ocellus calibrate wand --live --ui`, docs/UI.md): the
//! state of a wand calibration — the collection filling in, then the solve and its result
//! — published as one JSON text to a [`CalibrationFeed`], which every open page gets.
//!
//! The text (`"type": "calibration"`):
//! - `phase`: `collecting`, `solving`, `done` or `failed`; `elapsed_ms`, `total_ms` of the
//!   collection and the frame sets `dropped` because the calibration fell behind;
//! - the collection's counts as the console prints them ([`WandCollectionSummary`]:
//!   `cameras`, `frames`, `samples`, `per_camera`, `crowded`, `pair_common`) with
//!   `coverage_fraction` per camera on the console's 4×4 grid, and a finer grid per camera
//!   for the picture (`coverage`: `grid` = `[columns, rows]`, `counts` row-major);
//! - `min_pair_samples` and the `weakest` pair (`a`, `b`, `samples`);
//! - when done, `result`: the bundle adjustment's report (as `[metadata.wand]` holds it)
//!   and `out`, the file written; when failed, `error`.

use nalgebra::Point2;
use ocellus_triangulate::camera::CameraModel;
use serde_json::{Value, json};

use super::coverage::CoverageGrid;
use super::wand::{WandCollectionSummary, WandOutcome};
use crate::outputs::ui::CalibrationFeed;

/// Columns of the view's coverage grid (rows follow the image's aspect).
pub const VIEW_COLUMNS: u32 = 16;
/// Shortest interval between two published states while collecting: 250 ms.
const INTERVAL_NS: u64 = 250_000_000;

/// A wand calibration's state as the page shows it.
#[derive(Debug, Clone)]
pub struct WandView {
    feed: CalibrationFeed,
    grids: Vec<CoverageGrid>,
    min_pair_samples: usize,
    /// The collection's part of the text, as last published.
    collection: serde_json::Map<String, Value>,
    last_ns: u64,
}

impl WandView {
    /// A view of the calibration of `cameras` (in the calibration's order).
    pub fn new(feed: CalibrationFeed, cameras: &[CameraModel], min_pair_samples: usize) -> Self {
        let grids = cameras
            .iter()
            .map(|c| {
                let (w, h) = c.size();
                let rows = (f64::from(VIEW_COLUMNS) * f64::from(h) / f64::from(w.max(1)))
                    .round()
                    .clamp(1.0, 64.0) as u32;
                CoverageGrid::new((w, h), (VIEW_COLUMNS, rows))
            })
            .collect();
        let mut view = WandView {
            feed,
            grids,
            min_pair_samples,
            collection: serde_json::Map::new(),
            last_ns: 0,
        };
        view.collection.insert(
            "cameras".into(),
            json!(cameras.iter().map(|c| c.name()).collect::<Vec<_>>()),
        );
        view.publish("collecting", None);
        view
    }

    /// Counts one used detection of camera `camera` (the summary's coverage counts it
    /// too).
    pub fn add(&mut self, camera: usize, px: Point2<f64>) {
        if let Some(g) = self.grids.get_mut(camera) {
            g.add(px);
        }
    }

    /// The collection so far; published at most every 250 ms unless `force`.
    /// `progress` is the collection's `(elapsed, total)` in ms, `dropped` its lost sets.
    pub fn collecting(
        &mut self,
        c: &WandCollectionSummary,
        progress: Option<(u64, u64)>,
        dropped: u64,
        force: bool,
    ) {
        let now = ocellus_clock::monotonic_ns();
        if !force && self.last_ns != 0 && now < self.last_ns + INTERVAL_NS {
            return;
        }
        self.last_ns = now;
        let n = c.cameras.len();
        let weakest = (0..n)
            .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
            .min_by_key(|&(a, b)| c.pair_common[a][b])
            .map(|(a, b)| json!({"a": a, "b": b, "samples": c.pair_common[a][b]}));
        let (elapsed, total) = progress.unwrap_or((0, 0));
        let fields = [
            ("cameras", json!(c.cameras)),
            ("frames", json!(c.frames)),
            ("samples", json!(c.samples)),
            ("per_camera", json!(c.per_camera)),
            ("crowded", json!(c.crowded)),
            ("pair_common", json!(c.pair_common)),
            (
                "coverage_fraction",
                json!(
                    c.coverage
                        .iter()
                        .map(CoverageGrid::fraction)
                        .collect::<Vec<_>>()
                ),
            ),
            (
                "coverage",
                json!(
                    self.grids
                        .iter()
                        .map(|g| json!({"grid": g.grid(), "counts": g.counts()}))
                        .collect::<Vec<_>>()
                ),
            ),
            ("min_pair_samples", json!(self.min_pair_samples)),
            ("weakest", weakest.unwrap_or(Value::Null)),
            ("elapsed_ms", json!(elapsed)),
            ("total_ms", json!(total)),
            ("dropped", json!(dropped)),
        ];
        for (k, v) in fields {
            self.collection.insert(k.into(), v);
        }
        self.publish("collecting", None);
    }

    /// The collection is over; the bundle adjustment runs.
    pub fn solving(&mut self) {
        self.publish("solving", None);
    }

    /// The calibration is written.
    pub fn done(&mut self, outcome: &WandOutcome) {
        let mut result = serde_json::to_value(&outcome.report).unwrap_or(Value::Null);
        if let Value::Object(r) = &mut result {
            r.insert("out".into(), json!(outcome.out.display().to_string()));
            r.insert("origin_camera".into(), json!(outcome.origin_camera));
        }
        self.publish("done", Some(("result", result)));
    }

    /// The calibration failed with `error` (the console's message).
    pub fn failed(&mut self, error: &str) {
        self.publish("failed", Some(("error", json!(error))));
    }

    /// The feed the view publishes to.
    pub fn feed(&self) -> &CalibrationFeed {
        &self.feed
    }

    fn publish(&mut self, phase: &str, extra: Option<(&str, Value)>) {
        let mut m = self.collection.clone();
        m.insert("type".into(), json!("calibration"));
        m.insert("phase".into(), json!(phase));
        if let Some((k, v)) = extra {
            m.insert(k.into(), v);
        }
        self.feed.publish(Value::Object(m).to_string());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::coverage::DEFAULT_GRID;

    fn newest(feed: &CalibrationFeed) -> Value {
        serde_json::from_str(&feed.newest().unwrap()).unwrap()
    }

    #[test]
    fn states_carry_the_collection_and_end_with_the_result_or_the_error() {
        let cameras = crate::sim::cameras::demo_cameras(2).unwrap();
        let feed = CalibrationFeed::new();
        let mut view = WandView::new(feed.clone(), &cameras, 30);
        let v = newest(&feed);
        assert_eq!(v["type"], "calibration");
        assert_eq!(v["phase"], "collecting");
        let (w, h) = cameras[0].size();
        let mut c = WandCollectionSummary {
            cameras: vec!["a".into(), "b".into()],
            frames: 10,
            samples: 7,
            crowded: vec![0, 1],
            per_camera: vec![7, 5],
            pair_common: vec![vec![0, 5], vec![5, 0]],
            coverage: vec![CoverageGrid::new((w, h), DEFAULT_GRID); 2],
        };
        c.coverage[0].add(Point2::new(1.0, 1.0));
        view.add(0, Point2::new(1.0, 1.0));
        view.add(0, Point2::new(f64::from(w) - 1.0, f64::from(h) - 1.0));
        view.collecting(&c, Some((500, 1000)), 2, true);
        let v = newest(&feed);
        assert_eq!(v["samples"], 7);
        assert_eq!(v["per_camera"], json!([7, 5]));
        assert_eq!(v["weakest"], json!({"a": 0, "b": 1, "samples": 5}));
        assert_eq!(v["coverage_fraction"][0], 1.0 / 16.0);
        let g = &v["coverage"][0];
        let (cols, rows) = (
            g["grid"][0].as_u64().unwrap(),
            g["grid"][1].as_u64().unwrap(),
        );
        assert_eq!(cols, u64::from(VIEW_COLUMNS));
        let counts = g["counts"].as_array().unwrap();
        assert_eq!(counts.len() as u64, cols * rows);
        assert_eq!(counts[0], 1);
        assert_eq!(counts[counts.len() - 1], 1);
        assert_eq!(v["elapsed_ms"], 500);
        assert_eq!(v["dropped"], 2);
        // Within 250 ms of the last, a state is held back unless forced.
        c.samples = 8;
        view.collecting(&c, Some((600, 1000)), 2, false);
        assert_eq!(newest(&feed)["samples"], 7);
        view.solving();
        assert_eq!(newest(&feed)["phase"], "solving");
        view.failed("too few samples");
        let v = newest(&feed);
        assert_eq!(v["phase"], "failed");
        assert_eq!(v["error"], "too few samples");
        // The collection's counts stay on the page with the outcome.
        assert_eq!(v["samples"], 7);
    }
}
