//! Figures of the seeder comparison as PNG files: the paper's Fig. 6 (histogram of trials
//! to solve per problem, one bar colour per seeder) and a bar chart of success rates.
//!
//! Text (title, axis names, tick labels, legend) needs a TrueType font, and none ships with
//! the crate. `$DGCS_FONT` names one (TrueType/OpenType file); when it is unset, the first
//! readable of a few common system paths (DejaVu Sans, Liberation Sans, Arial) is used.
//! Without a font the figures are drawn without any text: bars, axes and grid lines, bar
//! colours in [`SERIES_COLOURS`] order (so `DGCS_FONT=none` gives text-free figures).

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::picture::{font_available, save_png_atomically, FAMILY};

/// Width and height of every figure in pixels.
pub const PLOT_SIZE: (u32, u32) = (800, 480);
/// One colour per series (seeder), cycled; bars are filled with exactly these.
pub const SERIES_COLOURS: [(u8, u8, u8); 6] = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
];

/// Why plotters could not draw a figure into its buffer.
pub type DrawFailure = DrawingAreaErrorKind<<BitMapBackend<'static> as DrawingBackend>::ErrorType>;

/// Why a figure could not be made.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum PlotError {
    #[error("nothing to plot: {0}")]
    Empty(&'static str),
    #[error("series '{series}': {message}")]
    Value { series: String, message: String },
    #[error("cannot draw {}", path.display())]
    Draw {
        path: PathBuf,
        #[source]
        source: DrawFailure,
    },
    #[error("cannot draw {}: figure buffer has the wrong size", path.display())]
    BufferSize { path: PathBuf },
    #[error("cannot write {}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: crate::files::PngError,
    },
}

/// Fig. 6: for each seeder, how many problems took 1, 2, …, `cap` trials to solve. Values
/// above `cap` count as `cap` (the paper's convention for unsolved problems); 0 is an error.
pub fn trials_histogram(
    series: &[(&str, Vec<usize>)],
    cap: usize,
    path: &Path,
) -> Result<(), PlotError> {
    if series.is_empty() || cap == 0 {
        return Err(PlotError::Empty("no series or a cap of 0"));
    }
    let mut counts = Vec::with_capacity(series.len());
    for (name, trials) in series {
        let mut bins = vec![0.0; cap];
        for &t in trials {
            if t == 0 {
                return Err(PlotError::Value {
                    series: name.to_string(),
                    message: "trials to solve start at 1".into(),
                });
            }
            bins[t.min(cap) - 1] += 1.0;
        }
        counts.push(bins);
    }
    let slots = series.len();
    let bars = counts
        .iter()
        .enumerate()
        .flat_map(|(s, bins)| {
            bins.iter().enumerate().map(move |(g, &value)| Bar {
                group: g,
                slot: s,
                slots,
                value,
                colour: s,
            })
        })
        .collect::<Vec<_>>();
    let mut groups: Vec<String> = (1..=cap).map(|t| t.to_string()).collect();
    groups[cap - 1] = format!("{cap}+");
    let legend: Vec<&str> = series.iter().map(|(n, _)| *n).collect();
    let texts = Texts {
        title: "Trials to solve",
        x: "trials until the first feasible solution (last bar: not solved within the cap)",
        y: "problems",
        y_whole: true,
    };
    let y_max = bars.iter().map(|b| b.value).fold(1.0, f64::max);
    grouped_bars(
        &bars,
        &groups,
        &legend,
        y_max,
        &texts,
        path,
        font_available(),
    )
}

/// Success rate (fraction in [0, 1]) of each seeder, one bar each in its own colour.
pub fn success_bars(series: &[(&str, f64)], path: &Path) -> Result<(), PlotError> {
    if series.is_empty() {
        return Err(PlotError::Empty("no series"));
    }
    if let Some((name, v)) = series.iter().find(|(_, v)| !(0.0..=1.0).contains(v)) {
        return Err(PlotError::Value {
            series: name.to_string(),
            message: format!("a success rate must lie in [0, 1], got {v}"),
        });
    }
    let bars: Vec<Bar> = series
        .iter()
        .enumerate()
        .map(|(i, &(_, value))| Bar::alone(i, value))
        .collect();
    let groups: Vec<String> = series.iter().map(|(n, _)| n.to_string()).collect();
    let texts = Texts {
        title: "Success rate",
        x: "seeder",
        y: "fraction of problems solved",
        y_whole: false,
    };
    grouped_bars(&bars, &groups, &[], 1.0, &texts, path, font_available())
}

/// Fig. 6 of the benchmark: for each seeder, `counts[k]` problems whose mean trials to solve
/// over the repetitions lies in [k+1, k+2), the last bin (k = cap−1) holding the mean of
/// exactly `cap` (never solved in any repetition, or solved only at the last trial).
pub fn mean_trials_histogram(series: &[(&str, Vec<usize>)], path: &Path) -> Result<(), PlotError> {
    let cap = series.first().map_or(0, |(_, c)| c.len());
    if series.is_empty() || cap == 0 {
        return Err(PlotError::Empty("no series or no bins"));
    }
    if let Some((name, c)) = series.iter().find(|(_, c)| c.len() != cap) {
        return Err(PlotError::Value {
            series: name.to_string(),
            message: format!("{} bins, the first series has {cap}", c.len()),
        });
    }
    let slots = series.len();
    let bars: Vec<Bar> = series
        .iter()
        .enumerate()
        .flat_map(|(s, (_, counts))| {
            counts.iter().enumerate().map(move |(g, &value)| Bar {
                group: g,
                slot: s,
                slots,
                value: value as f64,
                colour: s,
            })
        })
        .collect();
    let groups: Vec<String> = (1..=cap).map(|t| t.to_string()).collect();
    let legend: Vec<&str> = series.iter().map(|(n, _)| *n).collect();
    let texts = Texts {
        title: "Trials to solve (mean over repetitions)",
        x: "mean trials until the first feasible solution, whole trials (last bar: the cap)",
        y: "problems",
        y_whole: true,
    };
    let y_max = bars.iter().map(|b| b.value).fold(1.0, f64::max);
    grouped_bars(
        &bars,
        &groups,
        &legend,
        y_max,
        &texts,
        path,
        font_available(),
    )
}

/// Fig. 7: for each seeder, `solved[k]` problems solved within k+1 trials, one line per
/// seeder (points at 1..=cap trials), y from 0 to `problems`.
pub fn cumulative_solved(
    series: &[(&str, Vec<f64>)],
    problems: usize,
    path: &Path,
) -> Result<(), PlotError> {
    let cap = series.first().map_or(0, |(_, c)| c.len());
    if series.is_empty() || cap == 0 || problems == 0 {
        return Err(PlotError::Empty("no series, no trials or no problems"));
    }
    for (name, c) in series {
        if c.len() != cap {
            return Err(PlotError::Value {
                series: name.to_string(),
                message: format!("{} points, the first series has {cap}", c.len()),
            });
        }
        if let Some(v) = c.iter().find(|v| !(0.0..=problems as f64).contains(*v)) {
            return Err(PlotError::Value {
                series: name.to_string(),
                message: format!("{v} problems solved, out of {problems}"),
            });
        }
    }
    render_png(path, |buffer| {
        draw_lines(buffer, series, problems as f64, font_available())
    })
}

/// Draws a figure of [`PLOT_SIZE`] on a white buffer with `draw` and writes it to `path` as
/// a PNG, atomically.
fn render_png(
    path: &Path,
    draw: impl FnOnce(&mut [u8]) -> Result<(), DrawFailure>,
) -> Result<(), PlotError> {
    let (w, h) = PLOT_SIZE;
    let mut buffer = vec![255u8; (w * h * 3) as usize];
    draw(&mut buffer).map_err(|source| PlotError::Draw {
        path: path.to_path_buf(),
        source,
    })?;
    let picture = image::RgbImage::from_raw(w, h, buffer).ok_or_else(|| PlotError::BufferSize {
        path: path.to_path_buf(),
    })?;
    save_png_atomically(&picture, path).map_err(|source| PlotError::Write {
        path: path.to_path_buf(),
        source,
    })
}

fn draw_lines(
    buffer: &mut [u8],
    series: &[(&str, Vec<f64>)],
    y_max: f64,
    text: bool,
) -> Result<(), DrawFailure> {
    let cap = series[0].1.len() as f64;
    let root = BitMapBackend::with_buffer(buffer, PLOT_SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let mut builder = ChartBuilder::on(&root);
    builder.margin(20);
    if text {
        builder
            .caption("Problems solved within k trials", (FAMILY, 24))
            .x_label_area_size(50)
            .y_label_area_size(60);
    } else {
        builder.x_label_area_size(4).y_label_area_size(4);
    }
    let mut chart = builder.build_cartesian_2d(0.5..cap + 0.5, 0.0..y_max * 1.05)?;
    let mut mesh = chart.configure_mesh();
    mesh.light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(210, 210, 210));
    if text {
        mesh.x_labels(cap as usize)
            .x_label_formatter(&|v: &f64| format!("{v:.0}"))
            .y_labels(8)
            .label_style((FAMILY, 14))
            .axis_desc_style((FAMILY, 15))
            .x_desc("trials k")
            .y_desc("problems solved (mean over repetitions)");
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw()?;
    for (i, (name, solved)) in series.iter().enumerate() {
        let points: Vec<(f64, f64)> = solved
            .iter()
            .enumerate()
            .map(|(k, &v)| ((k + 1) as f64, v))
            .collect();
        let style = colour(i).stroke_width(3);
        let line = chart.draw_series(LineSeries::new(points.clone(), style))?;
        if text {
            line.label(name.to_string()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour(i).stroke_width(3))
            });
        }
        chart.draw_series(
            points
                .iter()
                .map(|&p| Circle::new(p, 4, colour(i).filled())),
        )?;
    }
    if text {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(RGBColor(200, 200, 200))
            .label_font((FAMILY, 15))
            .draw()?;
    }
    root.present()
}

/// One bar: in group `group` (an x tick), at position `slot` of `slots` side by side.
struct Bar {
    group: usize,
    slot: usize,
    slots: usize,
    value: f64,
    colour: usize,
}

impl Bar {
    /// The only bar of group `i`, in colour `i`.
    fn alone(i: usize, value: f64) -> Bar {
        Bar {
            group: i,
            slot: 0,
            slots: 1,
            value,
            colour: i,
        }
    }
}

struct Texts {
    title: &'static str,
    x: &'static str,
    y: &'static str,
    /// Label only whole numbers on the y axis (counts).
    y_whole: bool,
}

fn colour(i: usize) -> RGBColor {
    let (r, g, b) = SERIES_COLOURS[i % SERIES_COLOURS.len()];
    RGBColor(r, g, b)
}

/// Draws bars over groups 0..groups.len() with y from 0 to a little above `y_max` (with
/// text when `text`), then writes it.
fn grouped_bars(
    bars: &[Bar],
    groups: &[String],
    legend: &[&str],
    y_max: f64,
    texts: &Texts,
    path: &Path,
    text: bool,
) -> Result<(), PlotError> {
    render_png(path, |buffer| {
        draw_bars(buffer, bars, groups, legend, y_max, texts, text)
    })
}

fn draw_bars(
    buffer: &mut [u8],
    bars: &[Bar],
    groups: &[String],
    legend: &[&str],
    y_max: f64,
    texts: &Texts,
    text: bool,
) -> Result<(), DrawFailure> {
    let root = BitMapBackend::with_buffer(buffer, PLOT_SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let n = groups.len() as f64;
    // headroom above the tallest bar; more when the legend sits in the upper right
    let top = y_max * if legend.is_empty() { 1.1 } else { 1.3 };
    let mut builder = ChartBuilder::on(&root);
    builder.margin(20);
    if text {
        builder
            .caption(texts.title, (FAMILY, 24))
            .x_label_area_size(50)
            .y_label_area_size(60);
    } else {
        builder.x_label_area_size(4).y_label_area_size(4);
    }
    let mut chart = builder.build_cartesian_2d(-0.5..n - 0.5, 0.0..top)?;
    let mut mesh = chart.configure_mesh();
    mesh.disable_x_mesh()
        .x_labels(0)
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(210, 210, 210));
    let whole = |v: &f64| {
        if (v - v.round()).abs() < 1e-9 {
            format!("{v:.0}")
        } else {
            String::new()
        }
    };
    let fraction = |v: &f64| format!("{v:.1}");
    if text {
        if texts.y_whole {
            mesh.y_label_formatter(&whole);
        } else {
            mesh.y_label_formatter(&fraction);
        }
        mesh.y_labels(8)
            .label_style((FAMILY, 14))
            .axis_desc_style((FAMILY, 15))
            .x_desc(texts.x)
            .y_desc(texts.y);
    } else {
        mesh.y_labels(0);
    }
    mesh.draw()?;
    if !text {
        // plain grid lines at tenths of the axis (labels would need a font)
        let grid = (1..10).map(|k| {
            let y = top * k as f64 / 10.0;
            PathElement::new(vec![(-0.5, y), (n - 0.5, y)], RGBColor(225, 225, 225))
        });
        chart.draw_series(grid)?;
    }
    const GROUP_WIDTH: f64 = 0.8;
    for b in bars {
        let width = GROUP_WIDTH / b.slots as f64;
        let x0 = b.group as f64 - GROUP_WIDTH / 2.0 + b.slot as f64 * width;
        let rect = Rectangle::new(
            [(x0, 0.0), (x0 + width, b.value)],
            colour(b.colour).filled(),
        );
        chart.draw_series(std::iter::once(rect))?;
    }
    if text {
        let style = TextStyle::from((FAMILY, 14).into_font())
            .pos(Pos::new(HPos::Center, VPos::Top))
            .color(&BLACK);
        for (g, label) in groups.iter().enumerate() {
            let (x, y) = chart.backend_coord(&(g as f64, 0.0));
            root.draw(&Text::new(label.clone(), (x, y + 6), style.clone()))?;
        }
        for (i, name) in legend.iter().enumerate() {
            // swatch and name in the upper right corner, one line per series
            let (x, y) = (PLOT_SIZE.0 as i32 - 200, 50 + 22 * i as i32);
            root.draw(&Rectangle::new(
                [(x, y), (x + 16, y + 14)],
                colour(i).filled(),
            ))?;
            let style = TextStyle::from((FAMILY, 15).into_font()).color(&BLACK);
            root.draw(&Text::new(name.to_string(), (x + 24, y - 1), style))?;
        }
    }
    root.present()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Heights in pixels of the bars of one colour, left to right: runs of columns holding
    /// the colour whose lowest pixel is on the common baseline (legend swatches are not).
    fn bar_heights(img: &image::RgbImage, c: (u8, u8, u8)) -> Vec<u32> {
        let target = image::Rgb([c.0, c.1, c.2]);
        let column = |x: u32| {
            let rows: Vec<u32> = (0..img.height())
                .filter(|&y| *img.get_pixel(x, y) == target)
                .collect();
            rows.first().map(|&top| (top, *rows.last().unwrap()))
        };
        let mut runs: Vec<Vec<(u32, u32)>> = Vec::new();
        let mut previous = false;
        for x in 0..img.width() {
            match column(x) {
                Some(span) => {
                    if !previous {
                        runs.push(Vec::new());
                    }
                    runs.last_mut().unwrap().push(span);
                    previous = true;
                }
                None => previous = false,
            }
        }
        let baseline = runs.iter().flatten().map(|s| s.1).max().unwrap_or(0);
        runs.iter()
            .filter(|r| r[r.len() / 2].1 == baseline)
            .map(|r| {
                let (top, bottom) = r[r.len() / 2];
                bottom - top + 1
            })
            .collect()
    }

    #[test]
    fn histogram_bars_have_the_counts_relative_heights() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("trials.png");
        // Deep: 6 × 1, 3 × 2, 1 × cap (one above cap); Rand: 2 × 1, 4 × 3, 4 × 4
        let deep = [vec![1; 6], vec![2; 3], vec![7]].concat();
        let rand = [vec![1; 2], vec![3; 4], vec![4; 4]].concat();
        trials_histogram(&[("Deep", deep), ("Rand", rand)], 4, &path).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), PLOT_SIZE);
        let deep = bar_heights(&img, SERIES_COLOURS[0]);
        let rand = bar_heights(&img, SERIES_COLOURS[1]);
        assert_eq!((deep.len(), rand.len()), (3, 3), "{deep:?} {rand:?}");
        let unit = deep[0] as f64 / 6.0;
        for (h, count) in deep
            .iter()
            .zip([6.0, 3.0, 1.0])
            .chain(rand.iter().zip([2.0, 4.0, 4.0]))
        {
            assert!(
                (*h as f64 - count * unit).abs() <= 2.0,
                "{h} vs {count} × {unit}"
            );
        }
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "no temp file left"
        );
    }

    #[test]
    fn mean_trials_histogram_bars_have_the_counts_relative_heights() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mean.png");
        // the last bin stays empty: the legend swatches sit above it
        mean_trials_histogram(&[("a", vec![4, 0, 2, 0]), ("b", vec![1, 3, 0, 0])], &path).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        let a = bar_heights(&img, SERIES_COLOURS[0]);
        let b = bar_heights(&img, SERIES_COLOURS[1]);
        assert_eq!((a.len(), b.len()), (2, 2), "{a:?} {b:?}");
        let unit = a[0] as f64 / 4.0;
        for (h, count) in a.iter().zip([4.0, 2.0]).chain(b.iter().zip([1.0, 3.0])) {
            assert!(
                (*h as f64 - count * unit).abs() <= 2.0,
                "{h} vs {count} × {unit}"
            );
        }
        let e = mean_trials_histogram(&[("a", vec![1, 2]), ("b", vec![1])], &path).unwrap_err();
        assert!(e.to_string().contains("'b'"), "{e}");
    }

    #[test]
    fn cumulative_lines_rise_with_the_counts() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cum.png");
        // a climbs to all 10 problems, b stays at 2
        let series = [("a", vec![2.0, 6.0, 10.0]), ("b", vec![2.0, 2.0, 2.0])];
        cumulative_solved(&series, 10, &path).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        let rows = |c: (u8, u8, u8)| -> Vec<u32> {
            let target = image::Rgb([c.0, c.1, c.2]);
            (0..img.height())
                .filter(|&y| (0..img.width()).any(|x| *img.get_pixel(x, y) == target))
                .collect()
        };
        let (a, b) = (rows(SERIES_COLOURS[0]), rows(SERIES_COLOURS[1]));
        assert!(!a.is_empty() && !b.is_empty());
        // image rows grow downwards: a reaches far higher, b spans a thin band
        assert!(a[0] + 100 < b[0], "{} vs {}", a[0], b[0]);
        let err = cumulative_solved(&[("a", vec![11.0])], 10, &path).unwrap_err();
        assert!(matches!(err, PlotError::Value { .. }), "{err}");
    }

    #[test]
    fn success_bars_scale_with_the_rates() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("success.png");
        let series = [("Deep", 0.9), ("Rand", 0.3), ("Rand Data", 0.6)];
        success_bars(&series, &path).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), PLOT_SIZE);
        let h: Vec<u32> = (0..3)
            .map(|i| bar_heights(&img, SERIES_COLOURS[i])[0])
            .collect();
        let unit = h[0] as f64 / 0.9;
        for (h, rate) in h.iter().zip([0.9, 0.3, 0.6]) {
            assert!(
                (*h as f64 - rate * unit).abs() <= 2.0,
                "{h} vs {rate} × {unit}"
            );
        }
    }

    #[test]
    fn without_a_font_the_bars_are_the_same() {
        let dir = tempfile::tempdir().unwrap();
        let bars: Vec<Bar> = [3.0, 1.0]
            .iter()
            .enumerate()
            .map(|(i, &value)| Bar::alone(i, value))
            .collect();
        let groups = ["a".to_string(), "b".to_string()];
        let texts = Texts {
            title: "t",
            x: "x",
            y: "y",
            y_whole: true,
        };
        let mut heights = Vec::new();
        for text in [false, true] {
            let path = dir.path().join(format!("{text}.png"));
            grouped_bars(
                &bars,
                &groups,
                &["a"],
                3.0,
                &texts,
                &path,
                text && font_available(),
            )
            .unwrap();
            let img = image::open(&path).unwrap().to_rgb8();
            let h = [
                bar_heights(&img, SERIES_COLOURS[0]),
                bar_heights(&img, SERIES_COLOURS[1]),
            ];
            assert_eq!(h[0].len(), 1);
            assert!(
                (h[0][0] as f64 - 3.0 * h[1][0] as f64).abs() <= 3.0,
                "{h:?}"
            );
            heights.push(h);
        }
        // text takes room from the plot area, so heights may differ only when a font exists
        if !font_available() {
            assert_eq!(heights[0], heights[1]);
        }
    }

    #[test]
    fn bad_input_and_unwritable_paths_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("x.png");
        assert!(matches!(
            trials_histogram(&[], 10, &out),
            Err(PlotError::Empty(_))
        ));
        let e = trials_histogram(&[("Deep", vec![1, 0])], 10, &out).unwrap_err();
        assert!(e.to_string().contains("Deep"), "{e}");
        let e = success_bars(&[("Rand", 1.5)], &out).unwrap_err();
        assert!(matches!(e, PlotError::Value { .. }), "{e}");
        let missing = dir.path().join("no").join("x.png");
        let e = success_bars(&[("Rand", 0.5)], &missing).unwrap_err();
        assert!(matches!(e, PlotError::Write { .. }), "{e}");
        assert!(e.to_string().contains(&*missing.to_string_lossy()), "{e}");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
