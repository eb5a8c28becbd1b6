//! Drawing the dashboard with ratatui: on any backend (the terminal, or the test backend).
//!
//! From the top: the headline, the services table, latency (per stage, the stage colours of
//! `dualcam latency`'s plot) beside the sparkline of the last minute, the flight, the last
//! events, and the key help. A small terminal drops panes from the bottom up rather than
//! squeezing them illegible; below 40×8 it says how big it must be.

use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Cell, Paragraph, Row as TRow, Sparkline, Table};

use super::model::{Dash, StageRow};

/// The smallest terminal drawn at all.
pub const MIN: (u16, u16) = (40, 8);

/// A stage's colour: the same RGB as its line in the latency plot.
pub fn stage_colour(stage: &str) -> Color {
    let (r, g, b) = crate::plot::stage_colour(stage);
    Color::Rgb(r, g, b)
}

/// Draws `d` with the last second's `stages` into `f`.
pub fn draw(f: &mut Frame, d: &Dash, stages: &[StageRow]) {
    let area = f.area();
    if area.width < MIN.0 || area.height < MIN.1 {
        f.render_widget(
            Paragraph::new(format!(
                "dualcam top needs {}x{} (this is {}x{}); q quits",
                MIN.0, MIN.1, area.width, area.height
            )),
            area,
        );
        return;
    }
    let table_h = (d.rows.len() as u16 + 3).min(area.height.saturating_sub(2));
    let rest = area.height.saturating_sub(2 + table_h);
    // what fits below the table, in order of importance
    let lat_h = if rest >= 9 { 9 } else { 0 };
    let flight_h = if rest >= lat_h + 7 { 7 } else { 0 };
    let events_h = rest.saturating_sub(lat_h + flight_h);
    let chunks = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(table_h),
        Constraint::Length(lat_h),
        Constraint::Length(flight_h),
        Constraint::Length(events_h),
        Constraint::Length(1),
    ])
    .split(area);
    headline(f, chunks[0], d);
    services(f, chunks[1], d);
    if lat_h > 0 {
        latency(f, chunks[2], d, stages);
    }
    if flight_h > 0 {
        let lines: Vec<Line> = d.flight_line().into_iter().map(Line::from).collect();
        f.render_widget(
            Paragraph::new(lines).block(Block::default().borders(Borders::ALL).title(" flight ")),
            chunks[3],
        );
    }
    if events_h > 2 {
        let n = events_h.saturating_sub(2) as usize;
        let lines: Vec<Line> = d
            .events
            .iter()
            .skip(d.events.len().saturating_sub(n))
            .map(|e| Line::from(e.as_str()))
            .collect();
        f.render_widget(
            Paragraph::new(lines).block(Block::default().borders(Borders::ALL).title(" events ")),
            chunks[4],
        );
    }
    let help = if d.notice.is_empty() {
        "↑↓ select  r restart  s swap controller  x stop set  q quit".to_string()
    } else {
        d.notice.clone()
    };
    let style = if d.confirm.is_some() {
        Style::default().fg(Color::Black).bg(Color::Yellow)
    } else {
        Style::default().add_modifier(Modifier::DIM)
    };
    f.render_widget(Paragraph::new(help).style(style), chunks[5]);
}

fn headline(f: &mut Frame, area: Rect, d: &Dash) {
    let line = match &d.gone {
        Some(why) => Line::from(vec![
            Span::styled(
                " SET STOPPED ",
                Style::default().fg(Color::White).bg(Color::Red),
            ),
            Span::raw(format!(" {why}; q quits")),
        ]),
        None => Line::from(vec![
            Span::styled("dualcam ", Style::default().add_modifier(Modifier::BOLD)),
            Span::raw(format!(
                "{} | end-to-end p50 {:.0} µs p99 {:.0} µs",
                d.headline, d.e2e.0, d.e2e.1
            )),
        ]),
    };
    f.render_widget(Paragraph::new(line), area);
}

fn services(f: &mut Frame, area: Rect, d: &Dash) {
    let header = TRow::new(
        [
            "service", "pid", "gen", "state", "rst", "core", "prio", "loop Hz", "miss", "drop",
            "cpu %", "standby",
        ]
        .map(|h| Cell::from(h).style(Style::default().add_modifier(Modifier::BOLD))),
    );
    let rows = d.rows.iter().enumerate().map(|(i, r)| {
        let state_style = match r.state {
            "up" => Style::default().fg(Color::Green),
            "starting" => Style::default().fg(Color::Yellow),
            _ => Style::default().fg(Color::Red),
        };
        let cells = vec![
            Cell::from(if r.host.is_empty() {
                r.name.clone()
            } else {
                format!("{}:{}", r.host, r.name)
            }),
            Cell::from(r.pid.to_string()),
            Cell::from(if r.generation == 0 {
                "-".into()
            } else {
                r.generation.to_string()
            }),
            Cell::from(r.state).style(state_style),
            Cell::from(r.restarts.to_string()),
            Cell::from(if r.core < 0 {
                "-".into()
            } else {
                r.core.to_string()
            }),
            Cell::from(r.priority.to_string()),
            Cell::from(format!("{:.1}", r.loop_hz)),
            Cell::from(r.misses.to_string()),
            Cell::from(r.dropped.to_string()),
            Cell::from(r.cpu_pct.map_or("-".into(), |c| format!("{c:.1}"))),
            Cell::from(if r.promotions > 0 {
                format!("{} (promoted {})", r.standby, r.promotions)
            } else {
                r.standby.clone()
            }),
        ];
        let row = TRow::new(cells);
        if i == d.selected {
            row.style(Style::default().add_modifier(Modifier::REVERSED))
        } else {
            row
        }
    });
    let widths = [
        Constraint::Min(16),
        Constraint::Length(7),
        Constraint::Length(3),
        Constraint::Length(8),
        Constraint::Length(3),
        Constraint::Length(4),
        Constraint::Length(4),
        Constraint::Length(7),
        Constraint::Length(5),
        Constraint::Length(5),
        Constraint::Length(5),
        Constraint::Min(12),
    ];
    f.render_widget(
        Table::new(rows, widths)
            .header(header)
            .block(Block::default().borders(Borders::ALL).title(" services ")),
        area,
    );
}

fn latency(f: &mut Frame, area: Rect, d: &Dash, stages: &[StageRow]) {
    let cols = Layout::horizontal([Constraint::Length(46), Constraint::Min(10)]).split(area);
    let rows = stages.iter().map(|(name, p50, p99)| {
        TRow::new(vec![
            Cell::from(*name).style(Style::default().fg(stage_colour(name))),
            Cell::from(format!("{p50:.0}")),
            Cell::from(format!("{p99:.0}")),
        ])
    });
    f.render_widget(
        Table::new(
            rows,
            [
                Constraint::Length(24),
                Constraint::Length(8),
                Constraint::Length(8),
            ],
        )
        .header(TRow::new(["stage (last s)", "p50 µs", "p99 µs"]))
        .block(Block::default().borders(Borders::ALL).title(" latency ")),
        cols[0],
    );
    let data: Vec<u64> = d.spark.iter().copied().collect();
    let max = d.spark_p99.iter().copied().max().unwrap_or(0);
    f.render_widget(
        Sparkline::default()
            .block(Block::default().borders(Borders::ALL).title(format!(
                " end-to-end p50, last {} s (p99 max {max} µs) ",
                data.len()
            )))
            .data(&data)
            .style(Style::default().fg(stage_colour("end-to-end"))),
        cols[1],
    );
}

#[cfg(test)]
mod tests {
    use super::super::model::{Dash, Key, Row};
    use super::*;
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;
    use std::time::Instant;

    fn dash() -> Dash {
        let mut d = Dash::default();
        let rows = ["camera-ground", "controller", "transmitter"]
            .iter()
            .enumerate()
            .map(|(i, n)| Row {
                name: n.to_string(),
                pid: 4000 + i as u32,
                generation: u32::from(*n == "controller"),
                state: "up",
                loop_hz: 30.0,
                cpu_pct: Some(12.5),
                ..Row::default()
            })
            .collect();
        d.on_status(
            "3 services, 12 s".into(),
            rows,
            (912.0, 1430.0),
            Instant::now(),
        );
        d
    }

    fn screen(d: &Dash, w: u16, h: u16) -> String {
        let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
        let stages = vec![
            ("capture-publish", 120.0, 180.0),
            ("end-to-end", 912.0, 1430.0),
        ];
        t.draw(|f| draw(f, d, &stages)).unwrap();
        let buf = t.backend().buffer().clone();
        (0..h)
            .map(|y| {
                (0..w)
                    .map(|x| buf[(x, y)].symbol().to_string())
                    .collect::<String>()
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn a_full_screen_shows_every_pane() {
        let s = screen(&dash(), 120, 40);
        for want in [
            "end-to-end p50 912 µs p99 1430 µs",
            "camera-ground",
            "4001",
            "12.5",
            "capture-publish",
            " flight ",
            "pose       none yet",
            " events ",
            "r restart",
        ] {
            assert!(s.contains(want), "{want:?} missing from\n{s}");
        }
    }

    #[test]
    fn a_small_terminal_keeps_the_table_and_a_tiny_one_says_so() {
        let s = screen(&dash(), 60, 10);
        assert!(s.contains("transmitter"), "{s}");
        assert!(!s.contains(" flight "), "{s}");
        let s = screen(&dash(), 30, 5);
        assert!(s.contains("needs 40x8"), "{s}");
        // 1x1 and 0 rows: never a panic
        screen(&dash(), 1, 1);
        screen(&Dash::default(), 80, 24);
    }

    #[test]
    fn a_confirmation_and_a_stopped_set_are_shown() {
        let mut d = dash();
        d.on_key(Key::Char('x'));
        assert!(screen(&d, 100, 30).contains("stop the whole set? y/n"));
        d.on_gone("the supervisor is gone".into());
        let s = screen(&d, 100, 30);
        assert!(s.contains("SET STOPPED"), "{s}");
        assert!(s.contains("down"), "{s}");
    }
}
