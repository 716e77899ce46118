//! Drawing: [`draw`] renders the whole console from an [`App`] and nothing else.
//!
//! Layout, top to bottom: the header line (run, vehicle, state representation, policy), the
//! state band (the task state in big words, coloured by state), the body (left: live
//! telemetry or optimisation, the CAN link, the camera; right: the reward chart, the Table I
//! totals and the exploration noise), the log pane, the status line and the key menu.
//! Terminals below [`MIN_WIDTH`]×[`MIN_HEIGHT`] get the band, status and menu only.

use l2d_agent::messages::{EpisodeTask, OptimiseProgress, Telemetry};
use l2d_vehicle::LinkStatus;
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style, Stylize};
use ratatui::text::{Line, Span, Text};
use ratatui::widgets::{Bar, BarChart, BarGroup, Block, Clear, Gauge, Paragraph, Wrap};
use tracing::Level;

use crate::app::{App, MessageLevel, Overlay, Phase, episode_noun};
use crate::camera::CameraView;
use crate::keys::{Confirm, KEYS};

/// Narrowest terminal that gets the full screen.
pub const MIN_WIDTH: u16 = 60;
/// Shortest terminal that gets the full screen.
pub const MIN_HEIGHT: u16 = 18;

/// Colour of training episodes (chart, band, legend).
pub const TRAIN: Color = Color::Cyan;
/// Colour of test drives.
pub const TEST: Color = Color::Green;
/// Colour of undone episodes.
pub const UNDONE: Color = Color::DarkGray;
/// Colour of errors.
pub const ERROR: Color = Color::Red;

const DIM: Style = Style::new().fg(Color::DarkGray);
const LABEL: Style = Style::new().fg(Color::Gray);

/// Draw the console.
pub fn draw(frame: &mut Frame, app: &App) {
    let area = frame.area();
    if area.width < MIN_WIDTH || area.height < MIN_HEIGHT {
        let [band, _, status, menu] = area.layout(&Layout::vertical([
            Constraint::Length(2.min(area.height)),
            Constraint::Fill(1),
            Constraint::Length(1),
            Constraint::Length(1),
        ]));
        draw_band(frame, band, app);
        draw_status(frame, status, app);
        draw_menu(frame, menu, app);
        draw_overlay(frame, area, app);
        return;
    }
    let band_h = match area.height {
        40.. => 3,
        26.. => 2,
        _ => 1,
    };
    let log_h = (area.height / 5).clamp(3, 14);
    let [header, band, body, log, status, menu] = area.layout(&Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(band_h),
        Constraint::Min(8),
        Constraint::Length(log_h),
        Constraint::Length(1),
        Constraint::Length(1),
    ]));
    draw_header(frame, header, app);
    draw_band(frame, band, app);
    let [left, right] = body.layout(&Layout::horizontal([
        Constraint::Percentage(48),
        Constraint::Percentage(52),
    ]));
    draw_left(frame, left, app);
    draw_right(frame, right, app);
    draw_log(frame, log, app);
    draw_status(frame, status, app);
    draw_menu(frame, menu, app);
    draw_overlay(frame, area, app);
}

fn draw_header(frame: &mut Frame, area: Rect, app: &App) {
    let mut spans = vec![Span::styled(
        format!(" {} ", app.opts.title),
        Style::new().bold(),
    )];
    let mut field = |name: &str, value: String| {
        spans.push(Span::styled(format!(" {name} "), LABEL));
        spans.push(Span::styled(value, Style::new().bold()));
    };
    match &app.info {
        Some(info) => {
            field("run", info.run_id.clone());
            let vehicle = if app.vehicle.description.is_empty() {
                info.vehicle.description.clone()
            } else {
                app.vehicle.description.clone()
            };
            field("vehicle", vehicle);
            field("state", info.state.clone());
            field("policy", info.policy.clone());
        }
        None => spans.push(Span::styled(" waiting for the agent…", DIM)),
    }
    let help = Line::from(vec![
        Span::styled(" ? ", key_style(true)),
        Span::raw(" help "),
    ]);
    let [left, right] = area.layout(&Layout::horizontal([
        Constraint::Fill(1),
        Constraint::Length(help.width() as u16),
    ]));
    frame.render_widget(Line::from(spans), left);
    frame.render_widget(help, right);
}

/// The task state in words: (big words, detail). Also what tests read.
pub fn state_words(app: &App) -> (String, String) {
    let on_car = app.vehicle.link.is_some();
    match &app.phase {
        Phase::Connecting => ("CONNECTING".into(), "waiting for the agent to start".into()),
        Phase::Idle => {
            let words = match app.undone {
                Some((task, index)) => {
                    format!(
                        "IDLE · UNDONE {} {index}",
                        episode_noun(task).to_uppercase()
                    )
                }
                None => "IDLE".into(),
            };
            let detail = match &app.last_result {
                Some(r) => format!("choose a task · last: {r}"),
                None => "choose a task: t train · e test · u undo · d done".into(),
            };
            (words, detail)
        }
        Phase::Requested(task) => (
            format!("STARTING {}", task.name().to_uppercase()),
            "asked the agent, waiting for its answer".into(),
        ),
        Phase::Starting { task, index } => (
            format!("STARTING {} {index}", episode_noun(*task).to_uppercase()),
            String::new(),
        ),
        Phase::WaitingForReset {
            task,
            index,
            segment,
        } => {
            let what = match task {
                EpisodeTask::Train => format!("train episode {index}"),
                EpisodeTask::Test => format!("test drive {index}, segment {segment}"),
            };
            let how = if on_car {
                "reset the car onto the lane and engage the automation"
            } else {
                "the simulator resets the car"
            };
            ("WAITING FOR RESET".into(), format!("{what} · {how}"))
        }
        Phase::Running {
            task,
            index,
            segment,
        } => {
            let mut words = format!("RUNNING {} {index}", episode_noun(*task).to_uppercase());
            if *task == EpisodeTask::Test {
                words.push_str(&format!(" · SEGMENT {segment}"));
            }
            let detail = match &app.telemetry {
                Some(t) => format!("{:.1} m · {:.1} s · space takes over", t.distance_m, t.t_s),
                None => "space takes over".into(),
            };
            (words, detail)
        }
        Phase::Ended { task, index } => (
            format!("{} {index} ENDED", episode_noun(*task).to_uppercase()),
            app.last_result.clone().unwrap_or_default(),
        ),
        Phase::Optimising { index, progress } => (
            format!("OPTIMISING {}/{}", progress.step, progress.total),
            format!(
                "after train episode {index} · about {} left{}",
                duration(progress.eta_s),
                if on_car {
                    " · reset the car meanwhile"
                } else {
                    ""
                }
            ),
        ),
        Phase::Undoing => ("UNDOING".into(), "reverting the previous task".into()),
        Phase::Finishing => (
            "SAVING AND FINISHING".into(),
            "stopping the car, saving, writing the summary".into(),
        ),
        Phase::Finished => ("FINISHED".into(), "the run is saved".into()),
        Phase::Stopped => (
            "STOPPED: ERROR".into(),
            app.message
                .as_ref()
                .map(|m| m.text.clone())
                .unwrap_or_default(),
        ),
    }
}

/// The band's colours for the current state.
fn band_style(app: &App) -> Style {
    let (bg, fg) = match &app.phase {
        Phase::Connecting => (Color::DarkGray, Color::White),
        Phase::Idle => (Color::Blue, Color::White),
        Phase::Requested(_) | Phase::Starting { .. } => (Color::Gray, Color::Black),
        Phase::WaitingForReset { .. } | Phase::Undoing => (Color::Yellow, Color::Black),
        Phase::Running {
            task: EpisodeTask::Train,
            ..
        } => (TRAIN, Color::Black),
        Phase::Running {
            task: EpisodeTask::Test,
            ..
        } => (TEST, Color::Black),
        Phase::Ended { .. } => (Color::Gray, Color::Black),
        Phase::Optimising { .. } => (Color::LightBlue, Color::Black),
        Phase::Finishing | Phase::Finished => (Color::Magenta, Color::White),
        Phase::Stopped => (ERROR, Color::White),
    };
    Style::new().bg(bg).fg(fg)
}

fn draw_band(frame: &mut Frame, area: Rect, app: &App) {
    let (words, detail) = state_words(app);
    let style = band_style(app);
    let words = Span::styled(format!("  {words}  "), Style::new().bold());
    let lines = if area.height >= 3 {
        vec![
            Line::raw(""),
            Line::from(words),
            Line::from(format!("  {detail}")),
        ]
    } else if area.height == 2 {
        vec![Line::from(words), Line::from(format!("  {detail}"))]
    } else {
        vec![Line::from(vec![words, Span::raw(detail)])]
    };
    frame.render_widget(Paragraph::new(lines).style(style), area);
}

fn draw_left(frame: &mut Frame, area: Rect, app: &App) {
    let link = app.vehicle.link.as_ref();
    let [live, can, camera] = area.layout(&Layout::vertical([
        Constraint::Length(7),
        Constraint::Length(if link.is_some() { 3 } else { 0 }),
        Constraint::Min(3),
    ]));
    match &app.phase {
        Phase::Optimising { index, progress } => draw_optimise(frame, live, *index, progress),
        _ => draw_live(frame, live, app),
    }
    if let Some(link) = link {
        draw_can(frame, can, link);
    }
    draw_camera(frame, camera, app);
}

/// Whether the telemetry on screen is from an episode being driven now.
fn is_live(app: &App) -> bool {
    matches!(app.phase, Phase::Running { .. })
}

fn draw_live(frame: &mut Frame, area: Rect, app: &App) {
    let live = is_live(app);
    let title = match (&app.telemetry, live) {
        (Some(t), true) => format!(" Live · {} {} ", episode_noun(t.task), t.index),
        (Some(t), false) => format!(" Last episode · {} {} ", episode_noun(t.task), t.index),
        (None, _) => " Live ".into(),
    };
    let block = Block::bordered().title(title.bold());
    let inner = block.inner(area);
    frame.render_widget(block, area);
    let Some(t) = &app.telemetry else {
        let text = match &app.phase {
            Phase::WaitingForReset { .. } | Phase::Starting { .. } => "waiting for the episode…",
            _ => "no episode running",
        };
        frame.render_widget(Paragraph::new(Line::styled(text, DIM)), inner);
        return;
    };
    let lines = telemetry_lines(t, inner.width, app.opts.speed_limit_kmh, live);
    frame.render_widget(Paragraph::new(lines), inner);
}

/// The live block's lines: speed, set-point, steering command and measurement, distance.
fn telemetry_lines(t: &Telemetry, width: u16, limit_kmh: f32, live: bool) -> Vec<Line<'static>> {
    const LABEL_W: usize = 11;
    const VALUE_W: usize = 11;
    let bar_w = usize::from(width).saturating_sub(LABEL_W + VALUE_W).max(4);
    let scale = (limit_kmh * 1.25).max(1.0);
    let (speed_colour, steer_colour) = if live {
        let over = t.speed_kmh > limit_kmh;
        (
            if over { ERROR } else { Color::LightYellow },
            Color::LightCyan,
        )
    } else {
        (Color::DarkGray, Color::DarkGray)
    };
    let limit_at = ((limit_kmh / scale) * bar_w as f32) as usize;
    let speed_bar = |v: f32, colour: Color| -> Vec<Span<'static>> {
        let mut cells: Vec<char> = level_bar(v / scale, bar_w).chars().collect();
        let mut spans = Vec::new();
        // The limit marker, red, where the bar is empty.
        if limit_at < cells.len() && cells[limit_at] == ' ' {
            cells[limit_at] = '│';
        }
        let (before, after) = cells.split_at(limit_at.min(cells.len()));
        spans.push(Span::styled(
            before.iter().collect::<String>(),
            Style::new().fg(colour),
        ));
        if let Some((first, rest)) = after.split_first() {
            let first_style = if *first == '│' {
                Style::new().fg(ERROR)
            } else {
                Style::new().fg(colour)
            };
            spans.push(Span::styled(first.to_string(), first_style));
            spans.push(Span::styled(
                rest.iter().collect::<String>(),
                Style::new().fg(colour),
            ));
        }
        spans
    };
    let row = |label: &str, mut bar: Vec<Span<'static>>, value: String| {
        let mut spans = vec![Span::styled(format!("{label:<LABEL_W$}"), LABEL)];
        spans.append(&mut bar);
        spans.push(Span::styled(
            format!("{value:>VALUE_W$}"),
            Style::new().bold(),
        ));
        Line::from(spans)
    };
    vec![
        row(
            "speed",
            speed_bar(t.speed_kmh, speed_colour),
            format!("{:.1} km/h", t.speed_kmh),
        ),
        row(
            "set-point",
            speed_bar(t.setpoint_kmh, Color::Gray),
            format!("{:.1} km/h", t.setpoint_kmh),
        ),
        row(
            "steer cmd",
            centre_bar(t.steering_cmd, bar_w, steer_colour),
            steer(t.steering_cmd),
        ),
        row(
            "steer meas",
            centre_bar(t.steering_measured, bar_w, Color::Gray),
            steer(t.steering_measured),
        ),
        Line::from(vec![
            Span::styled(format!("{:<LABEL_W$}", "distance"), LABEL),
            Span::styled(format!("{:.1} m", t.distance_m), Style::new().bold()),
            Span::styled(format!("   {:.1} s   step {}", t.t_s, t.step), LABEL),
        ]),
    ]
}

/// `+0.23 R`, `-0.40 L`.
fn steer(v: f32) -> String {
    let side = if v > 0.005 {
        "R"
    } else if v < -0.005 {
        "L"
    } else {
        " "
    };
    format!("{v:+.2} {side}")
}

/// A left-to-right bar `width` cells wide filled to `frac` (0..1), in eighths of a cell.
pub fn level_bar(frac: f32, width: usize) -> String {
    const EIGHTHS: [char; 8] = [' ', '▏', '▎', '▍', '▌', '▋', '▊', '▉'];
    let frac = if frac.is_finite() {
        frac.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let eighths = (frac * width as f32 * 8.0).round() as usize;
    let mut s: String = "█".repeat(eighths / 8);
    if eighths / 8 < width {
        s.push(EIGHTHS[eighths % 8]);
    }
    while s.chars().count() < width {
        s.push(' ');
    }
    s
}

/// A centre-zero bar for -1..1: filled from the centre towards the value's side in half
/// cells, over a dim track, with the centre always marked.
pub fn centre_bar(v: f32, width: usize, colour: Color) -> Vec<Span<'static>> {
    let v = if v.is_finite() {
        v.clamp(-1.0, 1.0)
    } else {
        0.0
    };
    let half = width / 2;
    // Half-cells filled on the value's side.
    let n = (v.abs() * half as f32 * 2.0).round() as usize;
    let mut cells: Vec<(char, Style)> = vec![('─', DIM); width];
    let fill = Style::new().fg(colour);
    if v > 0.0 {
        for i in 0..n.div_ceil(2) {
            let c = if 2 * i + 1 == n { '▌' } else { '█' };
            if let Some(cell) = cells.get_mut(half + 1 + i) {
                *cell = (c, fill);
            }
        }
    } else if v < 0.0 {
        for i in 0..n.div_ceil(2) {
            let c = if 2 * i + 1 == n { '▐' } else { '█' };
            if let Some(cell) = half.checked_sub(1 + i).and_then(|j| cells.get_mut(j)) {
                *cell = (c, fill);
            }
        }
    }
    if let Some(c) = cells.get_mut(half) {
        *c = ('┼', Style::new().fg(Color::White));
    }
    cells
        .into_iter()
        .map(|(c, s)| Span::styled(c.to_string(), s))
        .collect()
}

fn draw_optimise(frame: &mut Frame, area: Rect, index: u64, p: &OptimiseProgress) {
    let block = Block::bordered().title(format!(" Optimising after train episode {index} ").bold());
    let inner = block.inner(area);
    frame.render_widget(block, area);
    let [steps, gauge, critic, actor, time] =
        inner.layout(&Layout::vertical([Constraint::Length(1); 5]));
    let ratio = if p.total > 0 {
        f64::from(p.step) / f64::from(p.total)
    } else {
        0.0
    };
    let ratio = ratio.clamp(0.0, 1.0);
    frame.render_widget(
        Line::from(vec![
            Span::styled("step ", LABEL),
            Span::styled(format!("{}/{}", p.step, p.total), Style::new().bold()),
            Span::styled(format!("   {:.0}%", ratio * 100.0), LABEL),
        ]),
        steps,
    );
    frame.render_widget(
        Gauge::default()
            .ratio(ratio)
            .label("")
            .gauge_style(Style::new().fg(Color::LightBlue).bg(Color::DarkGray))
            .use_unicode(true),
        gauge,
    );
    let loss = |name: &str, v: f32| {
        Line::from(vec![
            Span::styled(format!("{name:<12}"), LABEL),
            Span::styled(format!("{v:.4}"), Style::new().bold()),
        ])
    };
    frame.render_widget(loss("critic loss", p.critic_loss), critic);
    frame.render_widget(loss("actor loss", p.actor_loss), actor);
    frame.render_widget(
        Line::from(vec![
            Span::styled(duration(p.eta_s), Style::new().bold()),
            Span::styled(" left", LABEL),
            Span::styled(format!("   {} elapsed", duration(p.elapsed_s)), LABEL),
        ]),
        time,
    );
}

fn draw_can(frame: &mut Frame, area: Rect, link: &LinkStatus) {
    let automation = if link.engaged {
        Span::styled(
            " automation ENGAGED ",
            Style::new().bg(Color::Green).fg(Color::Black).bold(),
        )
    } else {
        Span::styled(
            " automation off ",
            Style::new().bg(Color::Yellow).fg(Color::Black),
        )
    };
    let block = Block::bordered()
        .title(format!(" CAN {} ", link.interface).bold())
        .title(Line::from(automation).right_aligned());
    let inner = block.inner(area);
    frame.render_widget(block, area);
    let errors = if link.decode_errors > 0 {
        Style::new().fg(Color::Yellow).bold()
    } else {
        LABEL
    };
    let line = Line::from(vec![
        Span::styled("rx ", LABEL),
        Span::styled(
            format!("{:.0}/s", link.rx_frames_per_s),
            Style::new().bold(),
        ),
        Span::styled("   tx ", LABEL),
        Span::styled(
            format!("{:.0}/s", link.tx_frames_per_s),
            Style::new().bold(),
        ),
        Span::styled("   errors ", LABEL),
        Span::styled(link.decode_errors.to_string(), errors),
    ]);
    frame.render_widget(line, inner);
}

fn draw_camera(frame: &mut Frame, area: Rect, app: &App) {
    let frame_img = app.telemetry.as_ref().and_then(|t| t.frame.as_ref());
    let live = is_live(app);
    let title = match frame_img {
        Some(img) if live => format!(" Camera {}×{} ", img.width, img.height),
        Some(img) => format!(" Camera {}×{} · last frame ", img.width, img.height),
        None => " Camera ".into(),
    };
    let block = Block::bordered().title(title.bold());
    let inner = block.inner(area);
    frame.render_widget(block, area);
    match frame_img {
        Some(img) => frame.render_widget(CameraView::new(img).dim(!live), inner),
        None => frame.render_widget(Paragraph::new(Line::styled("no frame", DIM)), inner),
    }
}

fn draw_right(frame: &mut Frame, area: Rect, app: &App) {
    let [chart, totals] = area.layout(&Layout::vertical([
        Constraint::Min(5),
        Constraint::Length(7),
    ]));
    draw_chart(frame, chart, app);
    draw_totals(frame, totals, app);
}

/// One bar of the reward chart: a training episode or a whole test drive.
#[derive(Clone, Debug, PartialEq)]
pub struct ChartBar {
    /// Train or test.
    pub task: EpisodeTask,
    /// The episode's or drive's number.
    pub index: u64,
    /// Metres driven (a test drive: over all its segments).
    pub metres: f32,
    /// Whether an undo reverted it.
    pub undone: bool,
    /// Whether it is being driven now.
    pub live: bool,
}

/// The chart's bars, in the order the episodes ran, with the running episode last.
pub fn chart_bars(app: &App) -> Vec<ChartBar> {
    let mut bars: Vec<ChartBar> = Vec::new();
    for e in &app.episodes {
        // A test drive's later segments add to the drive's bar (they follow it directly).
        let continues = |b: &&mut ChartBar| {
            e.task == EpisodeTask::Test
                && e.segment > 0
                && b.task == e.task
                && b.index == e.index
                && b.undone == e.undone
        };
        match bars.last_mut().filter(continues) {
            Some(bar) => bar.metres += e.distance_m,
            None => bars.push(ChartBar {
                task: e.task,
                index: e.index,
                metres: e.distance_m,
                undone: e.undone,
                live: false,
            }),
        }
    }
    if let (
        Phase::Running {
            task,
            index,
            segment,
        },
        Some(t),
    ) = (&app.phase, &app.telemetry)
    {
        let continues =
            |b: &&mut ChartBar| *segment > 0 && b.task == *task && b.index == *index && !b.undone;
        match bars.last_mut().filter(continues) {
            Some(bar) => {
                bar.metres += t.distance_m;
                bar.live = true;
            }
            None => bars.push(ChartBar {
                task: *task,
                index: *index,
                metres: t.distance_m,
                undone: false,
                live: true,
            }),
        }
    }
    bars
}

fn draw_chart(frame: &mut Frame, area: Rect, app: &App) {
    let bars = chart_bars(app);
    let legend = Line::from(vec![
        Span::raw(" "),
        Span::styled("■", Style::new().fg(TRAIN)),
        Span::raw(" train  "),
        Span::styled("■", Style::new().fg(TEST)),
        Span::raw(" T test  "),
        Span::styled("■", Style::new().fg(UNDONE)),
        Span::raw(" ✗ undone "),
    ]);
    let (bar_w, gap) = (4u16, 1u16);
    let fit = usize::from((area.width.saturating_sub(2) + gap) / (bar_w + gap)).max(1);
    let shown = &bars[bars.len().saturating_sub(fit)..];
    let mut title = " Reward per episode (m) ".to_string();
    if shown.len() < bars.len() {
        title.push_str(&format!("· last {} of {} ", shown.len(), bars.len()));
    }
    // The scale covers every bar (not only those shown) and at least 10 m, so that a short
    // first episode does not look like a full one.
    let max = bars.iter().map(|b| b.metres).fold(10.0f32, f32::max);
    let block = Block::bordered()
        .title(title.bold())
        .title(Line::from(format!(" top {} m ", metres_short(max))).right_aligned())
        .title_bottom(legend.right_aligned());
    let inner = block.inner(area);
    if bars.is_empty() {
        frame.render_widget(block, area);
        frame.render_widget(
            Paragraph::new(Line::styled("no episodes yet: t trains one", DIM)),
            inner,
        );
        return;
    }
    let chart_bars: Vec<Bar> = shown
        .iter()
        .map(|b| {
            let colour = match (b.undone, b.task) {
                (true, _) => UNDONE,
                (false, EpisodeTask::Train) => TRAIN,
                (false, EpisodeTask::Test) => TEST,
            };
            let label = match (b.task, b.undone) {
                (EpisodeTask::Train, false) => b.index.to_string(),
                (EpisodeTask::Train, true) => format!("✗{}", b.index),
                (EpisodeTask::Test, false) => format!("T{}", b.index),
                (EpisodeTask::Test, true) => format!("✗T{}", b.index),
            };
            let mut label_style = Style::new().fg(colour);
            if b.undone {
                label_style = label_style.add_modifier(Modifier::CROSSED_OUT);
            }
            if b.live {
                label_style = label_style.add_modifier(Modifier::BOLD | Modifier::SLOW_BLINK);
            }
            Bar::default()
                .value((b.metres.max(0.0) * 10.0).round() as u64)
                .text_value(metres_short(b.metres))
                .label(Line::styled(label, label_style))
                .style(Style::new().fg(colour))
                .value_style(Style::new().fg(Color::Black).bg(colour))
        })
        .collect();
    frame.render_widget(
        BarChart::default()
            .block(block)
            .data(BarGroup::default().bars(&chart_bars))
            .bar_width(bar_w)
            .bar_gap(gap)
            .max((max * 10.0).round() as u64),
        area,
    );
}

/// Metres in at most 4 characters: `7.5`, `42`, `245`, `1234`, `12k`.
fn metres_short(m: f32) -> String {
    if m < 9.95 {
        format!("{m:.1}")
    } else if m < 9999.5 {
        format!("{m:.0}")
    } else {
        format!("{:.0}k", m / 1000.0)
    }
}

fn draw_totals(frame: &mut Frame, area: Rect, app: &App) {
    let block = Block::bordered().title(" Totals (the paper's Table I) ".bold());
    let inner = block.inner(area);
    frame.render_widget(block, area);
    let table = app.table();
    let [cols, noise] = inner.layout(&Layout::vertical([
        Constraint::Length(4),
        Constraint::Length(1),
    ]));
    let [train, test] = cols.layout(&Layout::horizontal([
        Constraint::Percentage(45),
        Constraint::Percentage(55),
    ]));
    let kv = |k: &str, v: String, w: usize| {
        Line::from(vec![
            Span::styled(format!("{k:<w$}"), LABEL),
            Span::styled(v, Style::new().bold()),
        ])
    };
    frame.render_widget(
        Paragraph::new(vec![
            Line::styled("TRAINING", Style::new().fg(TRAIN).bold()),
            kv("episodes", table.train.episodes.to_string(), 10),
            kv("distance", format!("{:.1} m", table.train.distance_m), 10),
            kv("time", duration(table.train.time_s), 10),
        ]),
        train,
    );
    let test_lines = match table.test.drive {
        Some(drive) => vec![
            Line::from(vec![
                Span::styled("TEST", Style::new().fg(TEST).bold()),
                Span::styled(format!("  drive {drive}"), LABEL),
            ]),
            kv("distance", format!("{:.1} m", table.test.distance_m), 16),
            kv("disengagements", table.test.disengagements.to_string(), 16),
            kv(
                "m/disengagement",
                table
                    .test
                    .meters_per_disengagement
                    .map_or("– (none)".into(), |m| format!("{m:.1} m")),
                16,
            ),
        ],
        None => vec![
            Line::styled("TEST", Style::new().fg(TEST).bold()),
            Line::styled("none yet (e tests)", DIM),
        ],
    };
    frame.render_widget(Paragraph::new(test_lines), test);
    frame.render_widget(noise_line(app), noise);
}

/// `NOISE  0.71 · half-life 10 episodes · exploring`.
fn noise_line(app: &App) -> Line<'static> {
    let mut spans = vec![Span::styled("NOISE  ", Style::new().bold())];
    let scale = app.status.as_ref().map(|s| s.noise_scale);
    spans.push(Span::styled(
        scale.map_or("–".into(), |s| format!("{s:.2}")),
        Style::new().bold(),
    ));
    if let Some(info) = &app.info {
        spans.push(Span::styled(" · half-life ", LABEL));
        spans.push(Span::styled(
            format!("{} episodes", trim_float(info.noise_half_life)),
            Style::new().bold(),
        ));
    }
    if app.status.as_ref().is_some_and(|s| s.exploring) {
        spans.push(Span::styled(" · exploring", Style::new().fg(Color::Yellow)));
    }
    Line::from(spans)
}

/// `10` for 10.0, `2.5` for 2.5.
fn trim_float(v: f32) -> String {
    if v.fract() == 0.0 {
        format!("{v:.0}")
    } else {
        format!("{v}")
    }
}

/// `42 s`, `3m 05s`, `1h 02m`.
pub fn duration(s: f32) -> String {
    let s = if s.is_finite() {
        s.max(0.0).round() as u64
    } else {
        0
    };
    match s {
        0..60 => format!("{s} s"),
        60..3600 => format!("{}m {:02}s", s / 60, s % 60),
        _ => format!("{}h {:02}m", s / 3600, (s % 3600) / 60),
    }
}

fn draw_log(frame: &mut Frame, area: Rect, app: &App) {
    let block = Block::bordered().title(" Log ".bold()).border_style(DIM);
    let inner = block.inner(area);
    frame.render_widget(block, area);
    let n = usize::from(inner.height);
    let lines: Vec<Line> = app
        .log
        .iter()
        .skip(app.log.len().saturating_sub(n))
        .map(|l| {
            let style = match l.level {
                Level::ERROR => Style::new().fg(ERROR).bold(),
                Level::WARN => Style::new().fg(Color::Yellow),
                Level::INFO => Style::new(),
                _ => DIM,
            };
            Line::styled(l.text.clone(), style)
        })
        .collect();
    frame.render_widget(Paragraph::new(lines), inner);
}

fn draw_status(frame: &mut Frame, area: Rect, app: &App) {
    let line = match app.current_message() {
        Some(m) => {
            let style = match m.level {
                MessageLevel::Info => Style::new().fg(Color::LightGreen),
                MessageLevel::Refused => Style::new().fg(Color::Yellow).bold(),
                MessageLevel::Takeover => Style::new().bg(ERROR).fg(Color::White).bold(),
                MessageLevel::Error => Style::new().bg(ERROR).fg(Color::White).bold(),
            };
            Line::from(Span::styled(format!(" {} ", m.text), style))
        }
        None => Line::styled(format!(" {}", hint(app)), DIM),
    };
    frame.render_widget(line, area);
}

/// What the status line says when there is no message.
fn hint(app: &App) -> &'static str {
    match app.phase {
        Phase::Connecting => "starting…",
        Phase::Idle | Phase::Stopped => "choose a task with its key; ? shows every key",
        Phase::Running { .. } => "space takes over: the episode ends as a disengagement",
        Phase::Optimising { .. } => "optimising: keys t, e, u wait until it is done",
        Phase::Finishing | Phase::Finished => "finishing: Ctrl-C twice leaves without waiting",
        _ => "a task is under way",
    }
}

fn key_style(enabled: bool) -> Style {
    if enabled {
        Style::new().bg(Color::Gray).fg(Color::Black).bold()
    } else {
        Style::new().bg(Color::DarkGray).fg(Color::Black)
    }
}

/// A menu entry: key, label, enabled, and its own (key, label) styles if any.
type MenuItem<'a> = (&'a str, &'a str, bool, Option<(Style, Style)>);

fn draw_menu(frame: &mut Frame, area: Rect, app: &App) {
    let idle = !app.phase.is_busy() && !app.finishing && app.phase != Phase::Connecting;
    let can_undo = idle && app.undo_depth() > 0;
    let running = matches!(app.phase, Phase::Running { .. });
    let take_over = if running {
        (
            Style::new().bg(ERROR).fg(Color::White).bold(),
            Style::new().fg(ERROR).bold(),
        )
    } else {
        (key_style(true), Style::new())
    };
    let mut items: [MenuItem; 7] = [
        ("t", "train", idle, None),
        ("e", "test", idle, None),
        ("u", "undo", can_undo, None),
        ("d", "done", idle, None),
        ("space", "TAKE OVER", true, Some(take_over)),
        ("?", "help", true, None),
        ("q", "quit", !app.finishing, None),
    ];
    let line = |items: &[MenuItem], labels: bool| {
        let mut spans = Vec::new();
        for &(key, label, enabled, style) in items {
            let (key_st, label_st) =
                style.unwrap_or((key_style(enabled), if enabled { Style::new() } else { DIM }));
            spans.push(Span::styled(format!(" {key} "), key_st));
            // On a narrow terminal only the takeover keeps its words.
            if labels || key == "space" {
                spans.push(Span::styled(format!(" {label}  "), label_st));
            } else {
                spans.push(Span::raw(" "));
            }
        }
        Line::from(spans)
    };
    let full = line(&items, true);
    let menu = if full.width() <= usize::from(area.width) {
        full
    } else {
        // Narrow: the takeover and quit first, so they survive the cut.
        items.rotate_left(4);
        line(&items, false)
    };
    frame.render_widget(menu, area);
}

fn draw_overlay(frame: &mut Frame, area: Rect, app: &App) {
    // Popups never cover the status line and the menu (the takeover key stays in sight).
    let area = Rect {
        height: area.height.saturating_sub(2),
        ..area
    };
    match app.overlay {
        None => {}
        Some(Overlay::Help) => {
            let mut lines = vec![Line::raw("")];
            for (key, what) in KEYS {
                lines.push(Line::from(vec![
                    Span::styled(
                        format!("  {key:>7}  "),
                        Style::new().bold().fg(Color::LightYellow),
                    ),
                    Span::raw(*what),
                ]));
            }
            lines.push(Line::raw(""));
            lines.push(Line::styled(
                "  Keys that make no sense now are refused with a message below.",
                DIM,
            ));
            lines.push(Line::styled(
                "  Episodes are numbered from 0, as in summary.json.",
                DIM,
            ));
            let rect = popup(area, 74, lines.len() as u16 + 2);
            frame.render_widget(Clear, rect);
            frame.render_widget(
                Paragraph::new(lines).block(
                    Block::bordered()
                        .title(" Keys ".bold())
                        .title_bottom(
                            Line::from(" any key closes (space still takes over) ").right_aligned(),
                        )
                        .border_style(Style::new().fg(Color::LightYellow)),
                ),
                rect,
            );
        }
        Some(Overlay::Confirm(kind)) => {
            let (title, question) = match kind {
                Confirm::Done => (
                    " Done? ",
                    "Finish the run: save, write the summary and exit.",
                ),
                Confirm::Quit => (" Quit? ", "Stop the car, save, write the summary and exit."),
            };
            let text = Text::from(vec![
                Line::raw(""),
                Line::raw(question),
                Line::raw(""),
                Line::from(vec![
                    Span::styled(" y ", key_style(true)),
                    Span::raw(" yes     "),
                    Span::styled(" n ", key_style(true)),
                    Span::raw(" no (or Esc)"),
                ])
                .centered(),
            ]);
            let rect = popup(area, 60, 8);
            frame.render_widget(Clear, rect);
            frame.render_widget(
                Paragraph::new(text)
                    .wrap(Wrap { trim: true })
                    .centered()
                    .block(
                        Block::bordered()
                            .title(title.bold())
                            .border_style(Style::new().fg(Color::Yellow).bold()),
                    ),
                rect,
            );
        }
    }
}

/// A centred rectangle of at most `width`×`height` inside `area`.
fn popup(area: Rect, width: u16, height: u16) -> Rect {
    area.centered(
        Constraint::Length(width.min(area.width)),
        Constraint::Length(height.min(area.height)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::MessageLevel;
    use crate::keys::{Action, on_key};
    use crate::testutil::*;
    use l2d_agent::messages::{Event, Task};
    use l2d_vehicle::VehicleStatus;
    use ratatui::buffer::Buffer;

    fn fg_at(buf: &Buffer, (x, y): (u16, u16)) -> Color {
        buf[(x, y)].fg
    }

    /// The colour of the bar above a chart label: the value printed at the bar's foot has
    /// the bar's colour as its background.
    fn bar_colour_above(buf: &Buffer, label: &str) -> Color {
        // The chart is the right half of the body.
        let chart = Rect::new(
            buf.area.width / 2 - 3,
            3,
            buf.area.width / 2 + 3,
            buf.area.height - 3,
        );
        let (x, y) = find_in(buf, label, chart)
            .unwrap_or_else(|| panic!("no label {label:?}:\n{}", screen(buf)));
        let x0 = x.saturating_sub(2);
        (x0..x0 + 6)
            .map(|x| buf[(x, y - 1)].bg)
            .find(|bg| *bg != Color::Reset)
            .unwrap_or_else(|| panic!("no bar above {label:?}:\n{}", screen(buf)))
    }

    /// An app that has seen a bit of everything: two train episodes (one undone), a test
    /// drive with two segments, a running episode.
    fn busy_app() -> App {
        let mut app = idle_app(0);
        train_episode(&mut app, 0, 14.0);
        train_episode(&mut app, 1, 30.0);
        app.on_event(Event::TaskStarted {
            task: Task::Undo,
            index: 0,
        });
        app.on_event(Event::Undone {
            task: EpisodeTask::Train,
            index: 1,
        });
        app.on_event(Event::Idle(status(1)));
        train_episode(&mut app, 1, 20.0);
        app.on_event(Event::TaskStarted {
            task: Task::Test,
            index: 0,
        });
        for (segment, metres) in [(0, 100.0), (1, 150.0)] {
            app.on_event(Event::EpisodeEnded(record(
                EpisodeTask::Test,
                0,
                segment,
                metres,
                if segment == 0 {
                    "disengaged:left_lane"
                } else {
                    "route_complete"
                },
            )));
        }
        app.on_event(Event::Idle(status(3)));
        app
    }

    #[test]
    fn the_first_screen_shows_the_menu_the_run_and_the_noise_half_life() {
        let app = idle_app(0);
        let buf = render(&app, 100, 30);
        for text in [
            " t ",
            "train",
            " e ",
            "test",
            " u ",
            "undo",
            " d ",
            "done",
            " space ",
            "TAKE OVER",
            " ? ",
            "help",
            " q ",
            "quit",
        ] {
            must_find(&buf, text);
        }
        for text in [
            "run-42",
            "vehicle sim",
            "state vae",
            "policy learned",
            "IDLE",
        ] {
            must_find(&buf, text);
        }
        must_find(&buf, "half-life 12 episodes");
        must_find(&buf, "NOISE  0.71");
        must_find(&buf, "no episodes yet");
        // Undo has nothing to revert: its key is drawn disabled, train's enabled.
        let menu_row = buf.area.height - 1;
        let (ux, _) = rows(&buf)[menu_row as usize]
            .find(" u ")
            .map(|b| (b as u16, 0))
            .unwrap();
        let (tx, _) = rows(&buf)[menu_row as usize]
            .find(" t ")
            .map(|b| (b as u16, 0))
            .unwrap();
        assert_eq!(buf[(ux + 1, menu_row)].bg, Color::DarkGray);
        assert_eq!(buf[(tx + 1, menu_row)].bg, Color::Gray);
    }

    #[test]
    fn the_state_is_told_in_words() {
        let mut app = idle_app(1);
        assert_eq!(state_words(&app).0, "IDLE");
        app.on_event(Event::TaskStarted {
            task: Task::Train,
            index: 4,
        });
        app.on_event(Event::WaitingForReset {
            task: EpisodeTask::Train,
            index: 4,
            segment: 0,
            start_m: 0.0,
        });
        assert_eq!(state_words(&app).0, "WAITING FOR RESET");
        app.on_event(Event::Telemetry(Box::new(telemetry(EpisodeTask::Train, 4))));
        must_find(&render(&app, 100, 30), "RUNNING TRAIN EPISODE 4");
        app.on_event(Event::EpisodeEnded(record(
            EpisodeTask::Train,
            4,
            0,
            12.0,
            "disengaged:operator",
        )));
        app.on_event(Event::Optimising(progress(120)));
        let buf = render(&app, 100, 30);
        must_find(&buf, "OPTIMISING 120/250");
        must_find(&buf, "step 120/250   48%");
        must_find(&buf, "critic loss 0.0123");
        must_find(&buf, "actor loss  -1.5000");
        must_find(&buf, "12 s left");
        app.on_event(Event::Idle(status(2)));
        app.on_event(Event::TaskStarted {
            task: Task::Undo,
            index: 0,
        });
        assert_eq!(state_words(&app).0, "UNDOING");
        app.on_event(Event::Undone {
            task: EpisodeTask::Train,
            index: 4,
        });
        app.on_event(Event::Idle(status(1)));
        must_find(&render(&app, 100, 30), "IDLE · UNDONE TRAIN EPISODE 4");
        app.on_event(Event::TaskStarted {
            task: Task::Test,
            index: 2,
        });
        let mut t = telemetry(EpisodeTask::Test, 2);
        t.segment = 1;
        app.on_event(Event::Telemetry(Box::new(t)));
        assert_eq!(state_words(&app).0, "RUNNING TEST DRIVE 2 · SEGMENT 1");
    }

    #[test]
    fn the_chart_colours_train_and_test_and_marks_undone_episodes() {
        let app = busy_app();
        let buf = render(&app, 100, 30);
        // Bars: train 0, undone train 1, train 1 (again), test drive 0 (250 m over 2 segments).
        assert_eq!(bar_colour_above(&buf, " 0 "), TRAIN);
        assert_eq!(bar_colour_above(&buf, "✗1"), UNDONE);
        assert_eq!(fg_at(&buf, must_find(&buf, "✗1")), UNDONE, "the label too");
        assert!(
            buf[must_find(&buf, "✗1")]
                .modifier
                .contains(Modifier::CROSSED_OUT)
        );
        assert_eq!(bar_colour_above(&buf, "T0"), TEST);
        must_find(&buf, "250");
        must_find(&buf, "undone");
        let bars = chart_bars(&app);
        let summary: Vec<_> = bars
            .iter()
            .map(|b| (b.task, b.index, b.metres, b.undone))
            .collect();
        assert_eq!(
            summary,
            [
                (EpisodeTask::Train, 0, 14.0, false),
                (EpisodeTask::Train, 1, 30.0, true),
                (EpisodeTask::Train, 1, 20.0, false),
                (EpisodeTask::Test, 0, 250.0, false),
            ]
        );
    }

    #[test]
    fn the_running_episode_grows_its_own_bar() {
        let mut app = idle_app(0);
        train_episode(&mut app, 0, 14.0);
        app.on_event(Event::TaskStarted {
            task: Task::Train,
            index: 1,
        });
        app.on_event(Event::Telemetry(Box::new(telemetry(EpisodeTask::Train, 1))));
        let bars = chart_bars(&app);
        assert_eq!(bars.len(), 2);
        assert!(bars[1].live && bars[1].metres == 11.8, "{bars:?}");
    }

    #[test]
    fn the_totals_follow_the_papers_table() {
        let app = busy_app();
        let buf = render(&app, 100, 30);
        // Training: episodes 0 and 1 (the undone one does not count): 34 m,
        // 17 s of driving + 2 × 5 s optimising.
        must_find(&buf, "episodes  2");
        must_find(&buf, "distance  34.0 m");
        must_find(&buf, "time      27 s");
        must_find(&buf, "drive 0");
        must_find(&buf, "distance        250.0 m");
        must_find(&buf, "disengagements  1");
        must_find(&buf, "m/disengagement 250.0 m");
    }

    #[test]
    fn live_telemetry_shows_bars_figures_and_the_camera() {
        let mut app = idle_app(0);
        app.on_event(Event::TaskStarted {
            task: Task::Train,
            index: 0,
        });
        app.on_event(Event::Telemetry(Box::new(telemetry(EpisodeTask::Train, 0))));
        let buf = render(&app, 100, 30);
        must_find(&buf, "7.5 km/h");
        must_find(&buf, "8.0 km/h");
        must_find(&buf, "+0.50 R");
        must_find(&buf, "-0.25 L");
        must_find(&buf, "11.8 m");
        // The camera: half blocks in true colour inside its block.
        let (cx, cy) = must_find(&buf, "Camera 64×64");
        let camera_cells = (cy + 1..cy + 8)
            .flat_map(|y| (cx..cx + 40).map(move |x| (x, y)))
            .filter(|&p| buf[p].symbol() == "▀" && matches!(buf[p].fg, Color::Rgb(..)))
            .count();
        assert!(
            camera_cells > 50,
            "{camera_cells} camera cells:\n{}",
            screen(&buf)
        );
    }

    #[test]
    fn steering_bars_are_centre_zero() {
        let text = |spans: Vec<Span>| {
            spans
                .iter()
                .map(|s| s.content.to_string())
                .collect::<String>()
        };
        assert_eq!(text(centre_bar(0.0, 11, Color::Cyan)), "─────┼─────");
        assert_eq!(text(centre_bar(1.0, 11, Color::Cyan)), "─────┼█████");
        assert_eq!(text(centre_bar(-0.5, 11, Color::Cyan)), "──▐██┼─────");
        assert_eq!(text(centre_bar(0.3, 11, Color::Cyan)), "─────┼█▌───");
        assert_eq!(text(centre_bar(f32::NAN, 5, Color::Cyan)), "──┼──");
        assert_eq!(level_bar(0.5, 4), "██  ");
        assert_eq!(level_bar(2.0, 3), "███");
        assert_eq!(level_bar(0.0625, 2), "▏ ");
    }

    #[test]
    fn refusals_and_errors_show_in_the_status_line_errors_red() {
        let mut app = idle_app(0);
        let action = on_key(&app, crate::testutil::key('u'));
        app.apply(&action);
        let buf = render(&app, 100, 30);
        let at = must_find(&buf, "undo refused: nothing to undo");
        assert_eq!(fg_at(&buf, at), Color::Yellow);
        app.on_event(Event::Error("camera frame is 3 s old".into()));
        let buf = render(&app, 100, 30);
        let at = must_find(&buf, "error: camera frame is 3 s old");
        assert_eq!(buf[at].bg, ERROR);
        must_find(&buf, "STOPPED: ERROR");
        // The log pane has it too, in red.
        let at = must_find(&buf, "agent error: camera frame is 3 s old");
        assert_eq!(fg_at(&buf, at), ERROR);
        // Errors stay; a refusal fades after a while.
        app.tick(app.now + crate::app::MESSAGE_TTL * 2);
        assert_eq!(
            app.current_message().map(|m| m.level),
            Some(MessageLevel::Error)
        );
        app.apply(&Action::Refuse("x".into()));
        app.tick(app.now + crate::app::MESSAGE_TTL * 2);
        assert!(app.current_message().is_none());
    }

    #[test]
    fn log_lines_are_coloured_by_level() {
        let mut app = idle_app(0);
        app.push_log([
            crate::LogLine::new(Level::INFO, "00:01 agent: episode ended"),
            crate::LogLine::new(Level::ERROR, "00:02 vehicle: CAN bus off"),
        ]);
        let buf = render(&app, 100, 30);
        assert_eq!(fg_at(&buf, must_find(&buf, "CAN bus off")), ERROR);
        assert_eq!(fg_at(&buf, must_find(&buf, "episode ended")), Color::Reset);
    }

    #[test]
    fn the_can_panel_appears_for_a_can_car() {
        let mut app = idle_app(0);
        assert!(find(&render(&app, 100, 30), "CAN can0").is_none());
        app.on_event(Event::Vehicle(VehicleStatus {
            description: "can can0".into(),
            link: Some(LinkStatus {
                interface: "can0".into(),
                rx_frames_per_s: 512.0,
                tx_frames_per_s: 300.0,
                decode_errors: 3,
                engaged: true,
            }),
        }));
        let buf = render(&app, 100, 30);
        must_find(&buf, "CAN can0");
        must_find(&buf, "rx 512/s");
        must_find(&buf, "tx 300/s");
        must_find(&buf, "errors 3");
        must_find(&buf, "ENGAGED");
        must_find(&buf, "vehicle can can0");
    }

    #[test]
    fn popups_list_every_key_and_ask_before_quitting() {
        let mut app = idle_app(0);
        app.apply(&Action::ToggleHelp);
        let buf = render(&app, 100, 30);
        for (k, what) in KEYS {
            must_find(&buf, &format!("{k}  {}", &what[..20.min(what.len())]));
        }
        app.apply(&Action::Confirm(Confirm::Quit));
        let buf = render(&app, 100, 30);
        must_find(&buf, "Quit?");
        must_find(&buf, " y ");
        must_find(&buf, " n ");
    }

    #[test]
    fn every_state_renders_at_every_size_without_panicking() {
        let mut apps = vec![
            App::new(crate::ConsoleOptions::default()),
            idle_app(0),
            busy_app(),
        ];
        let mut running = busy_app();
        running.on_event(Event::TaskStarted {
            task: Task::Train,
            index: 2,
        });
        running.on_event(Event::Telemetry(Box::new(telemetry(EpisodeTask::Train, 2))));
        apps.push(running.clone());
        running.on_event(Event::Optimising(progress(3)));
        running.on_event(Event::Vehicle(VehicleStatus {
            description: "can can0".into(),
            link: Some(LinkStatus::default()),
        }));
        apps.push(running.clone());
        running.apply(&Action::ToggleHelp);
        apps.push(running.clone());
        running.apply(&Action::Confirm(Confirm::Done));
        apps.push(running);
        let mut many = idle_app(0);
        for i in 0..60 {
            train_episode(&mut many, i, 1.0 + i as f32 * 17.0);
        }
        apps.push(many);
        for app in &apps {
            for (w, h) in [
                (100, 30),
                (80, 24),
                (200, 60),
                (59, 17),
                (40, 10),
                (20, 3),
                (1, 1),
            ] {
                let buf = render(app, w, h);
                if h >= 3 {
                    must_find(&buf, "space");
                }
            }
        }
    }

    #[test]
    fn a_long_run_shows_the_latest_episodes() {
        let mut app = idle_app(0);
        for i in 0..60 {
            train_episode(&mut app, i, 5.0 + i as f32);
        }
        let buf = render(&app, 100, 30);
        let chart = Rect::new(47, 3, 53, 16);
        must_find(&buf, "Reward per episode (m) · last 10 of 60");
        assert!(find_in(&buf, " 59 ", chart).is_some(), "{}", screen(&buf));
        assert!(find_in(&buf, " 50 ", chart).is_some());
        assert!(
            find_in(&buf, " 49 ", chart).is_none(),
            "older ones scroll out"
        );
    }
}
