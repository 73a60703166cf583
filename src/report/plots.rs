//! Figures, drawn with plotters:
//!
//! (a) [`CurveFitFigure`]: the fitted samples in the fit's coordinates — F* = F_bottom/(ρ g S R̃)
//!     against x = h/R̃ (`linear`), lg F* against x (`semilog`), lg F* against lg x (`loglog`) —
//!     with both fitted segments (Eq. 8) and the breakpoint h0 marked;
//! (b) [`LateralFigure`]: F_lat-tangential and F_lat-normal (N) against h (mm) on log–log axes
//!     with the fitted laws F = 10^C h^A (Eqs. 6–7);
//! (c) [`KMuFigure`]: mean K against μ_pp with ±1 standard deviation bars, each series' fitted
//!     Eq. 10 branches K = lg(a + b μ) and the paper's Eq. 10;
//! (d) [`SeriesFigure`]: several curves on linear axes (a sweep's F_bottom against h, or its
//!     normalised collapse F* against x);
//! (e) [`FieldFigure`]: mean k ± sd against any swept field, one line per series (the
//!     confinement study's k against W/R̃, walls and periodic).
//!
//! Each is a [`Figure`]: one drawing function for every backend, written to a file (`.svg` or
//! `.png`, by extension) with [`Figure::write`] or to an SVG string with [`Figure::svg`].

use super::ReportError;
use crate::analysis::fit::{fit_points, CurveFit, FitModel, FitOptions, FitPoints};
use crate::analysis::normalise::Normalisation;
use crate::analysis::table::{paper_k_lg, Basis, Branch, FieldTable, KMuTable};
use crate::curve::Curve;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters_backend::{BackendColor, BackendCoord, DrawingErrorKind};
use std::path::Path;
use std::sync::OnceLock;

/// DejaVu Sans from Debian's fonts-dejavu-core (licence in `fonts/LICENSE`).
static DEJAVU_SANS: &[u8] = include_bytes!("fonts/DejaVuSans.ttf");

/// Pixel size of every figure.
pub const FIGURE_SIZE: (u32, u32) = (900, 640);

/// Registers the embedded font as plotters' "sans-serif" once per process. Both backends
/// need it: PNG to rasterise text, SVG to lay it out.
fn ensure_font() -> Result<(), ReportError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, DEJAVU_SANS).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(ReportError::Font)
    }
}

/// Output format of a figure file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlotFormat {
    Svg,
    Png,
}

impl PlotFormat {
    /// From the file extension (case-insensitive).
    pub fn from_path(path: &Path) -> Result<Self, ReportError> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("svg") => Ok(PlotFormat::Svg),
            Some("png") => Ok(PlotFormat::Png),
            _ => Err(ReportError::Format(path.to_path_buf())),
        }
    }
}

fn draw_err<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> ReportError {
    ReportError::Draw(e.to_string())
}

/// A figure: its data, drawn by one function on any plotters backend. [`Figure::write`]
/// renders it into a file (SVG or PNG by the extension), [`Figure::svg`] into an SVG string.
pub trait Figure {
    /// Draws the figure on `root`.
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), ReportError>
    where
        DB::ErrorType: 'static;

    /// Renders into the file `path`, `.svg` or `.png`; its folder must exist.
    fn write(&self, path: &Path) -> Result<(), ReportError>
    where
        Self: Sized,
    {
        let format = PlotFormat::from_path(path)?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            if !dir.is_dir() {
                return Err(ReportError::Io {
                    path: path.to_path_buf(),
                    message: format!("folder {} does not exist", dir.display()),
                });
            }
        }
        ensure_font()?;
        match format {
            PlotFormat::Svg => self.draw(SVGBackend::new(path, FIGURE_SIZE).into_drawing_area()),
            PlotFormat::Png => {
                self.draw(MarksFirst(BitMapBackend::new(path, FIGURE_SIZE)).into_drawing_area())
            }
        }
    }

    /// Renders into an SVG string.
    fn svg(&self) -> Result<String, ReportError>
    where
        Self: Sized,
    {
        ensure_font()?;
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, FIGURE_SIZE).into_drawing_area();
            self.draw(root)?;
        }
        Ok(svg)
    }
}

/// Text with each combining mark (U+0300–U+036F) moved before the character it belongs to:
/// plotters' bitmap text draws a combining mark over the glyph after it, so the tilde of
/// "R\u{303}" (R̃) landed on the next character. SVG text is laid out by the browser, which
/// places marks right, so only PNGs get this order.
fn marks_first(text: &str) -> String {
    let mut chars: Vec<char> = text.chars().collect();
    for i in 1..chars.len() {
        if ('\u{300}'..='\u{36f}').contains(&chars[i]) {
            chars.swap(i - 1, i);
        }
    }
    chars.into_iter().collect()
}

/// The PNG backend with its text passed through [`marks_first`]; everything else as is.
struct MarksFirst<'a>(BitMapBackend<'a>);

impl<'a> DrawingBackend for MarksFirst<'a> {
    type ErrorType = <BitMapBackend<'a> as DrawingBackend>::ErrorType;

    fn get_size(&self) -> (u32, u32) {
        self.0.get_size()
    }

    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.ensure_prepared()
    }

    fn present(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.present()
    }

    fn draw_pixel(
        &mut self,
        point: BackendCoord,
        color: BackendColor,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_pixel(point, color)
    }

    fn draw_line<S: plotters_backend::BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_line(from, to, style)
    }

    fn draw_rect<S: plotters_backend::BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_rect(upper_left, bottom_right, style, fill)
    }

    fn draw_path<S: plotters_backend::BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_path(path, style)
    }

    fn draw_circle<S: plotters_backend::BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_circle(center, radius, style, fill)
    }

    fn fill_polygon<S: plotters_backend::BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.fill_polygon(vert, style)
    }

    fn draw_text<TStyle: plotters_backend::BackendTextStyle>(
        &mut self,
        text: &str,
        style: &TStyle,
        pos: BackendCoord,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_text(&marks_first(text), style, pos)
    }

    fn estimate_text_size<TStyle: plotters_backend::BackendTextStyle>(
        &self,
        text: &str,
        style: &TStyle,
    ) -> Result<(u32, u32), DrawingErrorKind<Self::ErrorType>> {
        self.0.estimate_text_size(&marks_first(text), style)
    }

    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.blit_bitmap(pos, size, src)
    }
}

/// The legend box of every figure, at `position`.
fn draw_legend<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> Result<(), ReportError>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    CT: CoordTranslate,
{
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(draw_err)
}

/// A padded [lo, hi] range over finite values; `None` when there are none.
fn padded_range(values: impl IntoIterator<Item = f64>, pad: f64) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo.is_nan() || hi.is_nan() || lo > hi {
        return None;
    }
    let span = if hi > lo { hi - lo } else { lo.abs().max(1.0) };
    Some((lo - pad * span, hi + pad * span))
}

/// A positive range for log axes, widened by a factor; `None` when no value is > 0.
fn log_range(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo.is_nan() || hi.is_nan() || lo > hi {
        return None;
    }
    Some((lo / 1.5, hi * 1.5))
}

/// A log-axis tick: plain decimals between 0.01 and 10⁴, else one-digit scientific.
fn log_tick(v: f64) -> String {
    if (1e-2..1e4).contains(&v.abs()) {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{v:.0e}")
    }
}

// ---------------------------------------------------------------------------------------
// (a) the normalised curve and its two-segment fit
// ---------------------------------------------------------------------------------------

fn options_of(fit: &CurveFit) -> FitOptions {
    FitOptions {
        model: fit.model,
        origin: fit.origin,
        x_min: fit.x_min,
        x_max: fit.x_max,
        bootstrap_resamples: 0,
    }
}

fn draw_curve_fit<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    pts: &FitPoints,
    fit: &CurveFit,
) -> Result<(), ReportError>
where
    DB::ErrorType: 'static,
{
    let all_u = pts.u.iter().copied().chain(pts.outside.iter().map(|p| p.0));
    let (u_lo, u_hi) = padded_range(all_u, 0.03)
        .ok_or_else(|| ReportError::NoData("the fit uses no samples".into()))?;
    let (fit_lo, fit_hi) = padded_range(pts.u.iter().copied(), 0.0)
        .ok_or_else(|| ReportError::NoData("the fit uses no samples".into()))?;
    let line: Vec<(f64, f64)> = [fit_lo, fit.breakpoint, fit_hi]
        .into_iter()
        .map(|u| (u, fit.predict(u)))
        .collect();
    let all_v = pts
        .v
        .iter()
        .copied()
        .chain(pts.outside.iter().map(|p| p.1))
        .chain(line.iter().map(|p| p.1));
    let (v_lo, v_hi) =
        padded_range(all_v, 0.05).ok_or_else(|| ReportError::NoData("no finite force".into()))?;
    let (u_name, v_name) = fit.model.axis_names();
    let slope_text = match (fit.deep, fit.k_lg) {
        (Some(d), _) if fit.model == FitModel::Linear => {
            format!("k = {:.2} (deep), {:.2} (two-segment)", d.k, fit.slope)
        }
        (_, Some(k)) => format!("k = {:.2}, K = lg k = {:.3}", fit.slope, k),
        _ => format!("K = {:.3}", fit.slope),
    };
    let caption = format!(
        "{} fit ({} origin): h0/R = {:.3} (breakpoint), {}",
        fit.model, fit.origin, fit.h0_over_r, slope_text
    );

    root.fill(&WHITE).map_err(draw_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(u_lo..u_hi, v_lo..v_hi)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc(u_name)
        .y_desc(v_name)
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(draw_err)?;
    let grey = RGBColor(170, 170, 170);
    if !pts.outside.is_empty() {
        chart
            .draw_series(
                pts.outside
                    .iter()
                    .map(|&(u, v)| Circle::new((u, v), 2, grey.filled())),
            )
            .map_err(draw_err)?
            .label("outside the window")
            .legend(move |(x, y)| Circle::new((x, y), 3, grey.filled()));
    }
    chart
        .draw_series(
            pts.u
                .iter()
                .zip(&pts.v)
                .map(|(&u, &v)| Circle::new((u, v), 2, BLUE.filled())),
        )
        .map_err(draw_err)?
        .label(format!("samples ({} used)", pts.u.len()))
        .legend(|(x, y)| Circle::new((x, y), 3, BLUE.filled()));
    chart
        .draw_series(LineSeries::new(line.clone(), RED.stroke_width(2)))
        .map_err(draw_err)?
        .label("two-segment fit")
        .legend(|(x, y)| PathElement::new(vec![(x - 10, y), (x + 10, y)], RED.stroke_width(2)));
    if let Some(d) = fit.deep.filter(|_| fit.model == FitModel::Linear) {
        let green = RGBColor(0, 140, 60);
        chart
            .draw_series(LineSeries::new(
                [d.x_min, d.x_max].map(|x| (x, d.f0 + d.k * x)),
                green.stroke_width(2),
            ))
            .map_err(draw_err)?
            .label(format!(
                "primary slope over x in [{:.2}, {:.2}]",
                d.x_min, d.x_max
            ))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x - 10, y), (x + 10, y)], green.stroke_width(2))
            });
    }
    chart
        .draw_series(DashedLineSeries::new(
            vec![(fit.breakpoint, v_lo), (fit.breakpoint, v_hi)],
            6,
            4,
            BLACK.stroke_width(1),
        ))
        .map_err(draw_err)?
        .label(format!("h0: x = {:.3}", fit.h0_over_r))
        .legend(|(x, y)| PathElement::new(vec![(x - 10, y), (x + 10, y)], BLACK));
    draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    root.present().map_err(draw_err)
}

/// Figure (a): a curve's fit in the fit's coordinates.
pub struct CurveFitFigure<'a> {
    pts: FitPoints,
    fit: &'a CurveFit,
}

impl<'a> CurveFitFigure<'a> {
    pub fn new(
        curve: &Curve,
        norm: &Normalisation,
        fit: &'a CurveFit,
    ) -> Result<Self, ReportError> {
        Ok(CurveFitFigure {
            pts: fit_points(curve, norm, &options_of(fit))?,
            fit,
        })
    }
}

impl Figure for CurveFitFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), ReportError>
    where
        DB::ErrorType: 'static,
    {
        draw_curve_fit(root, &self.pts, self.fit)
    }
}

// ---------------------------------------------------------------------------------------
// (b) lateral forces, log–log
// ---------------------------------------------------------------------------------------

struct LateralData {
    tangential: Vec<(f64, f64)>,
    normal: Vec<(f64, f64)>,
}

fn lateral_data(curve: &Curve, origin_shift_m: f64) -> LateralData {
    let pick = |f: fn(&crate::curve::CurveSample) -> f64| -> Vec<(f64, f64)> {
        curve
            .samples
            .iter()
            .map(|s| ((s.depth_m - origin_shift_m) * 1e3, f(s)))
            .filter(|(h, v)| h.is_finite() && v.is_finite() && *h > 0.0 && *v > 0.0)
            .collect()
    };
    LateralData {
        tangential: pick(|s| s.f_lat_tangential_n),
        normal: pick(|s| s.f_lat_normal_n),
    }
}

fn draw_lateral<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    data: &LateralData,
    fit: &CurveFit,
) -> Result<(), ReportError>
where
    DB::ErrorType: 'static,
{
    let all = data.tangential.iter().chain(&data.normal);
    let (h_lo, h_hi) = log_range(all.clone().map(|p| p.0))
        .ok_or_else(|| ReportError::NoData("no lateral sample with h > 0 and F > 0".into()))?;
    let (f_lo, f_hi) = log_range(all.map(|p| p.1))
        .ok_or_else(|| ReportError::NoData("no lateral sample with h > 0 and F > 0".into()))?;
    let lat = &fit.lateral;
    let caption = match lat.ratio {
        Some(r) => format!("Lateral forces: F_t/F_n = 10^(C1 - C2) = {r:.3}"),
        None => "Lateral forces".to_string(),
    };
    root.fill(&WHITE).map_err(draw_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(72)
        .build_cartesian_2d((h_lo..h_hi).log_scale(), (f_lo..f_hi).log_scale())
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("h [mm]")
        .y_desc("F [N]")
        .x_label_formatter(&|v| log_tick(*v))
        .y_label_formatter(&|v| log_tick(*v))
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(draw_err)?;
    let orange = RGBColor(230, 120, 0);
    let series = [
        (
            &data.tangential,
            lat.a1,
            lat.c1,
            orange,
            "tangential",
            "A1",
            "C1",
        ),
        (&data.normal, lat.a2, lat.c2, BLUE, "normal", "A2", "C2"),
    ];
    for (points, a, c, color, name, a_name, c_name) in series {
        chart
            .draw_series(points.iter().map(|&p| Circle::new(p, 2, color.filled())))
            .map_err(draw_err)?
            .label(name.to_string())
            .legend(move |(x, y)| Circle::new((x, y), 3, color.filled()));
        if let (Some(a), Some(c)) = (a, c) {
            let line: Vec<(f64, f64)> = (0..=40)
                .map(|i| {
                    let h = h_lo * (h_hi / h_lo).powf(i as f64 / 40.0);
                    (h, 10f64.powf(c) * h.powf(a))
                })
                .filter(|(_, f)| *f >= f_lo && *f <= f_hi)
                .collect();
            chart
                .draw_series(LineSeries::new(line, color.stroke_width(2)))
                .map_err(draw_err)?
                .label(format!("lg F = {a:.3} lg h {c:+.3} ({a_name}, {c_name})"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x - 10, y), (x + 10, y)], color.stroke_width(2))
                });
        }
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    root.present().map_err(draw_err)
}

/// Figure (b): a curve's lateral forces with their power laws.
pub struct LateralFigure<'a> {
    data: LateralData,
    fit: &'a CurveFit,
}

impl<'a> LateralFigure<'a> {
    pub fn new(curve: &Curve, fit: &'a CurveFit) -> Self {
        LateralFigure {
            data: lateral_data(curve, fit.origin_shift_m),
            fit,
        }
    }
}

impl Figure for LateralFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), ReportError>
    where
        DB::ErrorType: 'static,
    {
        draw_lateral(root, &self.data, self.fit)
    }
}

// ---------------------------------------------------------------------------------------
// (c) K against μ
// ---------------------------------------------------------------------------------------

const SERIES_COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
];

/// ±1 sd bars with caps `cap` wide (x units) at each (x, mean, sd) point.
fn error_bars(
    points: &[(f64, f64, f64)],
    cap: f64,
    style: ShapeStyle,
) -> impl Iterator<Item = PathElement<(f64, f64)>> + '_ {
    points.iter().flat_map(move |&(x, y, sd)| {
        [
            vec![(x, y - sd), (x, y + sd)],
            vec![(x - cap, y - sd), (x + cap, y - sd)],
            vec![(x - cap, y + sd), (x + cap, y + sd)],
        ]
        .map(|s| PathElement::new(s, style))
    })
}

/// (μ, mean K, std K) of each row of each series on `basis`.
fn k_mu_points(table: &KMuTable, basis: Basis) -> Vec<Vec<(f64, f64, f64)>> {
    table
        .series
        .iter()
        .map(|s| {
            s.rows
                .iter()
                .filter_map(|r| {
                    let summary = match basis {
                        Basis::Material => &r.stats.k_lg,
                        Basis::Bulk => &r.stats.k_lg_bulk,
                    };
                    summary.mean.map(|m| (r.mu, m, summary.std.unwrap_or(0.0)))
                })
                .collect()
        })
        .collect()
}

fn draw_k_mu<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    table: &KMuTable,
    basis: Basis,
) -> Result<(), ReportError>
where
    DB::ErrorType: 'static,
{
    let points = k_mu_points(table, basis);
    let flat: Vec<(f64, f64, f64)> = points.iter().flatten().copied().collect();
    if flat.is_empty() {
        return Err(ReportError::NoData(format!(
            "no run has K on the {} basis",
            basis.label()
        )));
    }
    let (mu_lo, mu_hi) = padded_range(flat.iter().map(|p| p.0), 0.05)
        .ok_or_else(|| ReportError::NoData("no μ".into()))?;
    let mu_lo = mu_lo.max(0.0);
    let grid: Vec<f64> = (0..=100)
        .map(|i| mu_lo + (mu_hi - mu_lo) * i as f64 / 100.0)
        .collect();
    let paper: Vec<(f64, f64)> = grid.iter().map(|&m| (m, paper_k_lg(m))).collect();
    let k_values = flat
        .iter()
        .flat_map(|p| [p.1 - p.2, p.1 + p.2])
        .chain(paper.iter().map(|p| p.1));
    let (data_lo, data_hi) =
        padded_range(k_values, 0.08).ok_or_else(|| ReportError::NoData("no finite K".into()))?;
    // The fitted Eq. 10 per series and branch, kept within half a span of the data so that a
    // line heading for k = 0 (lg k → −∞) neither runs off the chart nor flattens it.
    let allowed = (data_hi - data_lo) * 0.5;
    let fitted: Vec<Vec<Vec<(f64, f64)>>> = table
        .series
        .iter()
        .map(|series| {
            [Branch::Low, Branch::High]
                .into_iter()
                .filter_map(|branch| series.eq10_fit(basis, branch).map(|eq| (branch, eq)))
                .map(|(branch, eq)| {
                    grid.iter()
                        .filter(|&&m| Branch::of(m) == branch)
                        .filter_map(|&m| eq.k_lg(m).map(|k| (m, k)))
                        .filter(|&(_, k)| k >= data_lo - allowed && k <= data_hi + allowed)
                        .collect::<Vec<_>>()
                })
                .filter(|curve| !curve.is_empty())
                .collect()
        })
        .collect();
    let (k_lo, k_hi) = fitted
        .iter()
        .flatten()
        .flatten()
        .fold((data_lo, data_hi), |(lo, hi), &(_, k)| {
            (lo.min(k), hi.max(k))
        });

    root.fill(&WHITE).map_err(draw_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("K = lg k against μ, {} basis", basis.label()),
            ("sans-serif", 22),
        )
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(mu_lo..mu_hi, k_lo..k_hi)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("μ_pp")
        .y_desc("K = lg k")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(draw_err)?;
    // The paper's Eq. 10, one dashed line per branch (it is discontinuous at μ = 0.5).
    for (i, branch) in [Branch::Low, Branch::High].into_iter().enumerate() {
        let part: Vec<(f64, f64)> = paper
            .iter()
            .copied()
            .filter(|p| Branch::of(p.0) == branch)
            .collect();
        let drawn = chart
            .draw_series(DashedLineSeries::new(part, 8, 5, BLACK.stroke_width(2)))
            .map_err(draw_err)?;
        if i == 0 {
            drawn
                .label("paper, Eq. 10")
                // dashed in the legend as in the plot: two dashes
                .legend(|(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(-11, 0), (-3, 0)], BLACK.stroke_width(2))
                        + PathElement::new(vec![(3, 0), (11, 0)], BLACK.stroke_width(2))
                });
        }
    }
    for (si, (series, pts)) in table.series.iter().zip(&points).enumerate() {
        let color = SERIES_COLORS[si % SERIES_COLORS.len()];
        let bar = color.stroke_width(1);
        chart
            .draw_series(error_bars(pts, 0.008 * (mu_hi - mu_lo), bar))
            .map_err(draw_err)?;
        chart
            .draw_series(
                pts.iter()
                    .map(|&(mu, k, _)| Circle::new((mu, k), 4, color.filled())),
            )
            .map_err(draw_err)?
            .label(format!("{} (mean ± sd)", series.label))
            .legend(move |(x, y)| Circle::new((x, y), 4, color.filled()));
        for (i, curve) in fitted[si].iter().enumerate() {
            let drawn = chart
                .draw_series(LineSeries::new(curve.clone(), color.stroke_width(2)))
                .map_err(draw_err)?;
            if i == 0 {
                drawn
                    .label(format!("{}: fitted Eq. 10", series.label))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x - 10, y), (x + 10, y)], color.stroke_width(2))
                    });
            }
        }
    }
    draw_legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    root.present().map_err(draw_err)
}

/// Figure (c): K against μ on one density basis.
pub struct KMuFigure<'a> {
    pub table: &'a KMuTable,
    pub basis: Basis,
}

impl Figure for KMuFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), ReportError>
    where
        DB::ErrorType: 'static,
    {
        draw_k_mu(root, self.table, self.basis)
    }
}

// ---------------------------------------------------------------------------------------
// (e) k against any swept field
// ---------------------------------------------------------------------------------------

/// (field value, mean k, sd k) of each row of each series with a numeric value.
fn field_points(table: &FieldTable) -> Vec<Vec<(f64, f64, f64)>> {
    table
        .series
        .iter()
        .map(|s| {
            s.rows
                .iter()
                .filter_map(|r| {
                    let x = r.value.as_f64()?;
                    let k = r.stats.k.mean?;
                    Some((x, k, r.stats.k.std.unwrap_or(0.0)))
                })
                .collect()
        })
        .collect()
}

fn draw_field<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    table: &FieldTable,
    x_scale: f64,
    x_label: &str,
) -> Result<(), ReportError>
where
    DB::ErrorType: 'static,
{
    let points: Vec<Vec<(f64, f64, f64)>> = field_points(table)
        .into_iter()
        .map(|s| {
            s.into_iter()
                .map(|(x, k, sd)| (x * x_scale, k, sd))
                .collect()
        })
        .collect();
    let flat: Vec<(f64, f64, f64)> = points.iter().flatten().copied().collect();
    let (x_lo, x_hi) = padded_range(flat.iter().map(|p| p.0), 0.05).ok_or_else(|| {
        ReportError::NoData(format!("no fitted run with a numeric {}", table.field))
    })?;
    let (y_lo, y_hi) = padded_range(flat.iter().flat_map(|p| [p.1 - p.2, p.1 + p.2]), 0.08)
        .ok_or_else(|| ReportError::NoData("no finite k".into()))?;
    root.fill(&WHITE).map_err(draw_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("k against {x_label}"), ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc("k (second slope of F* against h/R̃), mean ± sd")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(draw_err)?;
    for (si, (series, pts)) in table.series.iter().zip(&points).enumerate() {
        let color = SERIES_COLORS[si % SERIES_COLORS.len()];
        let bar = color.stroke_width(1);
        chart
            .draw_series(error_bars(pts, 0.008 * (x_hi - x_lo), bar))
            .map_err(draw_err)?;
        chart
            .draw_series(LineSeries::new(
                pts.iter().map(|&(x, k, _)| (x, k)),
                color.stroke_width(2),
            ))
            .map_err(draw_err)?;
        chart
            .draw_series(
                pts.iter()
                    .map(|&(x, k, _)| Circle::new((x, k), 4, color.filled())),
            )
            .map_err(draw_err)?
            .label(series.label.clone())
            .legend(move |(x, y)| Circle::new((x, y), 4, color.filled()));
    }
    draw_legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    root.present().map_err(draw_err)
}

/// (e): mean k ± sd against the swept field of a [`FieldTable`], one line per
/// series, the field's values multiplied by `x_scale` (e.g. 1/R̃ to plot W/R̃) and labelled
/// `x_label`.
pub struct FieldFigure<'a> {
    pub table: &'a FieldTable,
    /// Factor on the field's values (e.g. 100 for W/R̃ with R̃ = 10 mm).
    pub x_scale: f64,
    pub x_label: &'a str,
}

impl Figure for FieldFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), ReportError>
    where
        DB::ErrorType: 'static,
    {
        draw_field(root, self.table, self.x_scale, self.x_label)
    }
}

/// One line of a multi-curve figure: a label and its (x, y) points in the axes' units.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

/// Titles of a multi-curve figure.
#[derive(Clone, Debug, PartialEq)]
pub struct Axes<'a> {
    pub title: &'a str,
    pub x: &'a str,
    pub y: &'a str,
}

/// (d): several curves on linear axes, one colour each (e.g. F_bottom
/// against h for every run of a sweep, or the normalised collapse F* against x).
pub struct SeriesFigure<'a> {
    pub axes: &'a Axes<'a>,
    pub series: &'a [Series],
}

impl Figure for SeriesFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), ReportError>
    where
        DB::ErrorType: 'static,
    {
        draw_series(root, self.axes, self.series)
    }
}

fn draw_series<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    axes: &Axes,
    series: &[Series],
) -> Result<(), ReportError>
where
    DB::ErrorType: 'static,
{
    let all = || series.iter().flat_map(|s| s.points.iter());
    let (x_lo, x_hi) = padded_range(all().map(|p| p.0), 0.02)
        .ok_or_else(|| ReportError::NoData(format!("{}: no points", axes.title)))?;
    let (y_lo, y_hi) = padded_range(all().map(|p| p.1), 0.05)
        .ok_or_else(|| ReportError::NoData(format!("{}: no points", axes.title)))?;
    root.fill(&WHITE).map_err(draw_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(axes.title, ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc(axes.x)
        .y_desc(axes.y)
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(draw_err)?;
    for (k, s) in series.iter().enumerate() {
        let colour = Palette99::pick(k).to_rgba();
        chart
            .draw_series(LineSeries::new(
                s.points.iter().copied(),
                colour.stroke_width(2),
            ))
            .map_err(draw_err)?
            .label(s.label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    root.present().map_err(draw_err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::fit::tests::{norm_for, Synthetic};
    use crate::analysis::fit::{fit_curve, FitModel};
    use crate::analysis::table::{k_mu_table, paper_k, RunSummary};
    use crate::spec::RunSpec;

    fn noisy() -> Synthetic {
        Synthetic {
            x0: 0.6,
            k1: 4.0,
            k: 20.0,
            f_start: 0.5,
            sigma: 0.3,
            ar1: 0.0,
            seed: 3,
        }
    }

    fn fitted(model: FitModel) -> (Curve, Normalisation, CurveFit) {
        let norm = norm_for("cylinder", 0.020, 1500.0, Some(0.6));
        let curve = noisy().curve(&norm);
        let options = FitOptions {
            model,
            x_max: Some(2.2),
            ..FitOptions::default()
        };
        let fit = fit_curve(&curve, &norm, &options).unwrap();
        (curve, norm, fit)
    }

    /// Width and height from a PNG's IHDR chunk, after checking the signature.
    fn png_size(bytes: &[u8]) -> Option<(u32, u32)> {
        if bytes.len() < 24 || &bytes[..8] != b"\x89PNG\r\n\x1a\n" {
            return None;
        }
        let w = u32::from_be_bytes(bytes[16..20].try_into().ok()?);
        let h = u32::from_be_bytes(bytes[20..24].try_into().ok()?);
        Some((w, h))
    }

    fn friction_sweep() -> KMuTable {
        let mut runs = Vec::new();
        for mu in [0.1, 0.2, 0.3, 0.4, 0.5, 0.7, 0.9] {
            for seed in [1u64, 2] {
                let spec = RunSpec::from_toml(&format!(
                    "[bed]\nseed = {seed}\n[material]\nfriction_pp = {mu}\n"
                ))
                .unwrap();
                let norm = Normalisation::from_spec(&spec, Some(0.6)).unwrap();
                let syn = Synthetic {
                    k: 0.6 * paper_k(mu),
                    seed: seed * 100 + (mu * 10.0) as u64,
                    ..noisy()
                };
                let fit = fit_curve(&syn.curve(&norm), &norm, &FitOptions::default()).unwrap();
                runs.push(RunSummary::from_spec(&spec, Some(fit)).unwrap());
            }
        }
        k_mu_table(&runs)
    }

    #[test]
    fn log_ticks_are_short() {
        assert_eq!(log_tick(9.999999e-5), "1e-4");
        assert_eq!(log_tick(0.1), "0.1");
        assert_eq!(log_tick(10.0), "10");
        assert_eq!(log_tick(2.5e6), "2e6");
    }

    #[test]
    fn combining_marks_go_before_their_character_for_the_bitmap_text() {
        assert_eq!(marks_first("h/R\u{303}"), "h/\u{303}R");
        assert_eq!(
            marks_first("F* = F/(ρgSR\u{303}) at x"),
            "F* = F/(ρgS\u{303}R) at x"
        );
        assert_eq!(marks_first("plain"), "plain");
    }

    #[test]
    fn the_embedded_font_lays_out_text() {
        ensure_font().unwrap();
        let font: FontDesc = ("sans-serif", 20).into_font();
        let ((x0, _), (x1, _)) = font.layout_box("h0/R = 0.6").unwrap();
        assert!(x1 - x0 > 50, "text width {}", x1 - x0);
    }

    #[test]
    fn curve_fit_figure_in_svg_and_png() {
        let dir = tempfile::tempdir().unwrap();
        for model in [FitModel::Linear, FitModel::Semilog, FitModel::Loglog] {
            let (curve, norm, fit) = fitted(model);
            let svg = CurveFitFigure::new(&curve, &norm, &fit)
                .and_then(|f| f.svg())
                .unwrap();
            assert!(svg.starts_with("<svg") && svg.contains("<text"), "{model}");
            assert!(svg.contains("h0/R"), "the caption names h0");
            assert!(
                svg.contains("outside the window"),
                "x_max leaves samples out"
            );
            let png = dir.path().join(format!("fit-{model}.png"));
            CurveFitFigure::new(&curve, &norm, &fit)
                .and_then(|f| f.write(&png))
                .unwrap();
            let bytes = std::fs::read(&png).unwrap();
            assert_eq!(png_size(&bytes), Some(FIGURE_SIZE));
            let file = dir.path().join(format!("fit-{model}.svg"));
            CurveFitFigure::new(&curve, &norm, &fit)
                .and_then(|f| f.write(&file))
                .unwrap();
            assert!(std::fs::read_to_string(&file).unwrap().contains("</svg>"));
        }
    }

    #[test]
    fn lateral_figure_in_svg_and_png() {
        let (curve, _, fit) = fitted(FitModel::Linear);
        let svg = LateralFigure::new(&curve, &fit).svg().unwrap();
        assert!(svg.contains("tangential") && svg.contains("normal"));
        assert!(svg.contains("2.429"), "the fitted A1 is in the legend");
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("lateral.png");
        LateralFigure::new(&curve, &fit).write(&png).unwrap();
        assert_eq!(png_size(&std::fs::read(&png).unwrap()), Some(FIGURE_SIZE));
    }

    #[test]
    fn k_mu_figure_in_svg_and_png() {
        let table = friction_sweep();
        for basis in [Basis::Bulk, Basis::Material] {
            let svg = KMuFigure {
                table: &table,
                basis,
            }
            .svg()
            .unwrap();
            assert!(svg.contains("paper, Eq. 10") && svg.contains("fitted Eq. 10"));
            assert!(svg.contains(basis.label()));
        }
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("k_mu.png");
        KMuFigure {
            table: &table,
            basis: Basis::Bulk,
        }
        .write(&png)
        .unwrap();
        assert_eq!(png_size(&std::fs::read(&png).unwrap()), Some(FIGURE_SIZE));
    }

    #[test]
    fn plots_that_cannot_be_made_are_errors() {
        let (mut curve, norm, fit) = fitted(FitModel::Linear);
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(
            CurveFitFigure::new(&curve, &norm, &fit)
                .and_then(|f| f.write(&dir.path().join("fit.jpg"))),
            Err(ReportError::Format(_))
        ));
        assert!(matches!(
            CurveFitFigure::new(&curve, &norm, &fit)
                .and_then(|f| f.write(&dir.path().join("missing/fit.svg"))),
            Err(ReportError::Io { .. })
        ));
        for s in curve.samples.iter_mut() {
            s.f_lat_normal_n = 0.0;
            s.f_lat_tangential_n = 0.0;
        }
        assert!(matches!(
            LateralFigure::new(&curve, &fit).svg(),
            Err(ReportError::NoData(_))
        ));
        assert!(matches!(
            CurveFitFigure::new(&Curve::default(), &norm, &fit).and_then(|f| f.svg()),
            Err(ReportError::Analysis(_))
        ));
        assert!(matches!(
            KMuFigure {
                table: &k_mu_table(&[]),
                basis: Basis::Bulk
            }
            .svg(),
            Err(ReportError::NoData(_))
        ));
    }
}
