//! Loss curves: one CSV row per logged step and a PNG plot per run.
//!
//! Text in the plot needs a font (`picture::font_available`); without one the curves
//! are drawn without labels (the CSV header and docs/learning.md carry the legend).

use std::path::Path;

use plotters::prelude::*;

use crate::picture::{font_available, FAMILY};

use super::checkpoint::write_atomic;
use super::{io_err, LearnError, Result};

/// Losses of one logged generator step.
#[derive(Debug, Clone, PartialEq)]
pub struct LossRow {
    pub factor: usize,
    pub step: usize,
    /// E D(fake) − E D(real) + λ·penalty (the critic minimizes it).
    pub critic: f32,
    /// The critic's Wasserstein estimate E D(real) − E D(fake).
    pub wasserstein: f32,
    pub penalty: f32,
    /// −E D(fake) + β·analytic (the generator minimizes it).
    pub generator: f32,
    /// E‖φ(G(z, c); τ)‖² with c from the data (NaN-free: 0 when the factor has no features).
    pub analytic: f32,
    /// The same with c sampled by the upstream modules (chain fine-tuning; 0 before it).
    pub chain: f32,
    /// The inverse-kinematics augmentation's squared distance to its targets (0 without).
    pub ik: f32,
    /// The mode-covering term: mean over data rows of the squared distance to the nearest
    /// of `cover_samples` generated samples on the row's conditioning (0 without).
    pub cover: f32,
}

pub const CSV_HEADER: &str =
    "factor,step,critic,wasserstein,penalty,generator,analytic,chain,ik,cover";

pub fn to_csv(rows: &[LossRow]) -> String {
    let mut s = String::from(CSV_HEADER);
    s.push('\n');
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{}\n",
            r.factor,
            r.step,
            r.critic,
            r.wasserstein,
            r.penalty,
            r.generator,
            r.analytic,
            r.chain,
            r.ik,
            r.cover
        ));
    }
    s
}

/// Reads a CSV written by [`to_csv`] (for resuming); files written before the `cover`
/// column (9 fields) read it as 0.
pub fn read_csv(path: &Path) -> Result<Vec<LossRow>> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let bad =
        |line: usize, why: &str| LearnError::Data(format!("{}:{line}: {why}", path.display()));
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 9 && f.len() != 10 {
            return Err(bad(i + 1, "expected 10 fields"));
        }
        let int = |k: usize| f[k].parse::<usize>().map_err(|_| bad(i + 1, "bad integer"));
        let num = |k: usize| f[k].parse::<f32>().map_err(|_| bad(i + 1, "bad number"));
        rows.push(LossRow {
            factor: int(0)?,
            step: int(1)?,
            critic: num(2)?,
            wasserstein: num(3)?,
            penalty: num(4)?,
            generator: num(5)?,
            analytic: num(6)?,
            chain: num(7)?,
            ik: num(8)?,
            cover: if f.len() == 10 { num(9)? } else { 0.0 },
        });
    }
    Ok(rows)
}

pub fn write_csv(path: &Path, rows: &[LossRow]) -> Result<()> {
    write_atomic(path, to_csv(rows).as_bytes())
}

/// Plots the Wasserstein estimate, generator loss and analytic term of every factor, one
/// panel per factor, into a PNG (written atomically).
pub fn plot_png(path: &Path, rows: &[LossRow], factor_names: &[String]) -> Result<()> {
    let (w, h) = (900u32, 260 * factor_names.len().max(1) as u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    draw(&mut buf, (w, h), rows, factor_names).map_err(|e| {
        LearnError::Data(format!(
            "{}: cannot draw the loss plot: {e}",
            path.display()
        ))
    })?;
    write_png(path, buf, (w, h))
}

/// Encodes an RGB buffer as PNG and writes it atomically.
pub fn write_png(path: &Path, rgb: Vec<u8>, (w, h): (u32, u32)) -> Result<()> {
    let img = image::RgbImage::from_raw(w, h, rgb).expect("buffer matches size");
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| LearnError::Data(format!("{}: PNG encoding failed: {e}", path.display())))?;
    write_atomic(path, &bytes)
}

/// A curve of the plot: its name, colour and value per row.
type Series = (&'static str, RGBColor, fn(&LossRow) -> f32);

fn draw(
    buf: &mut [u8],
    size: (u32, u32),
    rows: &[LossRow],
    names: &[String],
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let n = names.len().max(1);
    let text = font_available();
    let root = BitMapBackend::with_buffer(buf, size).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((n, 1));
    let series: [Series; 6] = [
        ("wasserstein", BLUE, |r| r.wasserstein),
        ("generator", RED, |r| r.generator),
        ("analytic", GREEN, |r| r.analytic),
        ("chain", MAGENTA, |r| r.chain),
        ("ik", CYAN, |r| r.ik),
        ("cover", BLACK, |r| r.cover),
    ];
    for (f, panel) in panels.iter().enumerate() {
        let mine: Vec<&LossRow> = rows.iter().filter(|r| r.factor == f).collect();
        let max_step = mine.iter().map(|r| r.step).max().unwrap_or(1).max(1) as f32;
        let (lo, hi) = mine
            .iter()
            .flat_map(|r| series.iter().map(move |(_, _, get)| get(r)))
            .filter(|v| v.is_finite())
            .fold((0.0f32, 1e-3f32), |(lo, hi), v| (lo.min(v), hi.max(v)));
        let mut builder = ChartBuilder::on(panel);
        builder
            .margin(10)
            .x_label_area_size(if text { 25 } else { 0 });
        builder.y_label_area_size(if text { 50 } else { 0 });
        if text {
            builder.caption(names.get(f).map_or("", |s| s.as_str()), (FAMILY, 18));
        }
        let mut chart = builder.build_cartesian_2d(0f32..max_step, lo..hi)?;
        if text {
            chart.configure_mesh().draw()?;
        } else {
            chart
                .configure_mesh()
                .disable_x_mesh()
                .disable_y_mesh()
                .x_labels(0)
                .y_labels(0)
                .draw()?;
        }
        for (name, color, get) in series {
            let line = chart.draw_series(LineSeries::new(
                mine.iter().map(|r| (r.step as f32, get(r))),
                &color,
            ))?;
            if text {
                line.label(name)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
            }
        }
        if text {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows() -> Vec<LossRow> {
        (0..20)
            .map(|i| LossRow {
                factor: i % 2,
                step: i / 2 * 10,
                critic: -(i as f32) * 0.1,
                wasserstein: i as f32 * 0.1,
                penalty: 0.01,
                generator: 1.0 - i as f32 * 0.05,
                analytic: 2.0 / (1.0 + i as f32),
                chain: if i > 10 { 1.0 / i as f32 } else { 0.0 },
                ik: 0.5 / (i + 1) as f32,
                cover: 0.3 / (i + 2) as f32,
            })
            .collect()
    }

    #[test]
    fn csv_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("losses.csv");
        write_csv(&p, &rows()).unwrap();
        assert_eq!(read_csv(&p).unwrap(), rows());
    }

    #[test]
    fn csv_without_the_cover_column_reads_it_as_zero() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("losses.csv");
        std::fs::write(
            &p,
            "factor,step,critic,wasserstein,penalty,generator,analytic,chain,ik\n\
             1,20,-0.5,0.6,0.01,2.5,0.3,0,0\n",
        )
        .unwrap();
        let r = read_csv(&p).unwrap();
        assert_eq!(
            (r.len(), r[0].step, r[0].analytic, r[0].cover),
            (1, 20, 0.3, 0.0)
        );
        std::fs::write(&p, "header\n1,20,-0.5\n").unwrap();
        let e = read_csv(&p).unwrap_err().to_string();
        assert!(e.contains("losses.csv:2"), "{e}");
    }

    #[test]
    fn plot_is_a_png_with_drawn_curves() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("losses.png");
        plot_png(&p, &rows(), &["a".into(), "b|a".into()]).unwrap();
        let img = image::open(&p).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (900, 520));
        let blue = img.pixels().filter(|px| px.0 == [0, 0, 255]).count();
        assert!(blue > 40, "only {blue} blue pixels");
    }
}
