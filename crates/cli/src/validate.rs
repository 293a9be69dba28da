//! `granflow validate`: runs the validation cases of granflow-cases and writes a report
//! (Markdown table of computed against reference values, PNG plots) into a folder.

use crate::report::{Series, Style, heatmap, plot};
use anyhow::Context;
use granflow_cases::validation::{CASES, Validation};
use std::fmt::Write as _;
use std::path::Path;

fn render(v: &Validation, dir: &Path, md: &mut String) -> anyhow::Result<()> {
    writeln!(md, "## {} — {}\n", v.name, v.title)?;
    writeln!(
        md,
        "| quantity | computed | reference | error | tolerance | pass | source |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|---|")?;
    for c in &v.checks {
        writeln!(
            md,
            "| {} | {:.6e} | {:.6e} | {:.2e}{} | {:.1e} | {} | {} |",
            c.quantity,
            c.computed,
            c.reference,
            c.error(),
            if c.at_least {
                " (shortfall; at least the reference)"
            } else if c.absolute {
                ""
            } else {
                " (rel.)"
            },
            c.tolerance,
            if c.passed() { "yes" } else { "**NO**" },
            c.source
        )?;
    }
    writeln!(md)?;
    for n in &v.notes {
        writeln!(md, "- {n}")?;
    }
    if !v.notes.is_empty() {
        writeln!(md)?;
    }
    for p in &v.plots {
        let series: Vec<Series> = p
            .curves
            .iter()
            .map(|c| Series {
                label: c.label.clone(),
                points: c.points.clone(),
                style: if c.markers {
                    Style::Markers
                } else if c.label.starts_with("granflow") {
                    Style::Line
                } else {
                    Style::DashedLine
                },
            })
            .collect();
        plot(
            &dir.join(&p.file),
            &p.title,
            &p.x_label,
            &p.y_label,
            &series,
            p.log_y,
        )
        .with_context(|| format!("plot {}", p.file))?;
        // the plotted numbers as CSV beside the picture
        let csv_name = std::path::Path::new(&p.file).with_extension("csv");
        let mut csv = format!(
            "series,{},{}\n",
            p.x_label.replace(',', ";"),
            p.y_label.replace(',', ";")
        );
        for c in &p.curves {
            for (x, y) in &c.points {
                csv.push_str(&format!("\"{}\",{x:e},{y:e}\n", c.label.replace('"', "'")));
            }
        }
        std::fs::write(dir.join(&csv_name), csv)
            .with_context(|| format!("write {}", csv_name.display()))?;
        writeln!(
            md,
            "![{}]({}) ([data]({}))\n",
            p.title,
            p.file,
            csv_name.display()
        )?;
    }
    for p in &v.pictures {
        heatmap(
            &dir.join(&p.file),
            &p.title,
            (&p.x_label, &p.y_label, &p.value_label),
            p.cells,
            p.extent,
            &p.values,
            p.range,
        )
        .with_context(|| format!("picture {}", p.file))?;
        writeln!(md, "![{}]({})\n", p.title, p.file)?;
    }
    Ok(())
}

pub fn main(name: Option<&str>, all: bool, list: bool, dir: &Path) -> anyhow::Result<i32> {
    if list || (name.is_none() && !all) {
        println!("validation cases (granflow validate NAME | --all):");
        for (n, _) in CASES {
            println!("  {n}");
        }
        return Ok(if list { 0 } else { 2 });
    }
    let chosen: Vec<_> = match name {
        Some(n) if !all => {
            let Some(c) = CASES.iter().find(|(k, _)| *k == n) else {
                eprintln!(
                    "error: unknown validation case `{n}`; known: {}",
                    CASES.iter().map(|c| c.0).collect::<Vec<_>>().join(", ")
                );
                return Ok(2);
            };
            vec![*c]
        }
        _ => CASES.to_vec(),
    };
    std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
    let mut md = String::from("# granflow validation report\n\n");
    writeln!(
        md,
        "granflow {}, {} threads.\n",
        env!("CARGO_PKG_VERSION"),
        rayon::current_num_threads()
    )?;
    let mut failed = 0;
    let mut summary =
        String::from("| case | checks | passed | wall time [s] |\n|---|---|---|---|\n");
    let mut body = String::new();
    for (n, f) in chosen {
        eprintln!("validate {n} ...");
        let t = std::time::Instant::now();
        match f() {
            Ok(v) => {
                let pass = v.checks.iter().filter(|c| c.passed()).count();
                failed += v.checks.len() - pass;
                writeln!(
                    summary,
                    "| {n} | {} | {pass} | {:.1} |",
                    v.checks.len(),
                    t.elapsed().as_secs_f64()
                )?;
                render(&v, dir, &mut body)?;
                eprintln!("  {pass}/{} checks passed", v.checks.len());
            }
            Err(e) => {
                failed += 1;
                writeln!(
                    summary,
                    "| {n} | error | 0 | {:.1} |",
                    t.elapsed().as_secs_f64()
                )?;
                writeln!(body, "## {n}\n\nerror: {e}\n")?;
                eprintln!("  error: {e}");
            }
        }
    }
    md.push_str(&summary);
    md.push('\n');
    md.push_str(&body);
    let path = dir.join("report.md");
    std::fs::write(&path, md).with_context(|| format!("write {}", path.display()))?;
    eprintln!("wrote {}", path.display());
    Ok(if failed == 0 { 0 } else { 1 })
}
