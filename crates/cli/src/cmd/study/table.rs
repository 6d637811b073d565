//! A study's table, written twice: Markdown for reading, CSV for plotting elsewhere.

use super::write;
use anyhow::Result;
use std::path::Path;

/// Rows of text cells under a header.
pub struct Table {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    /// An empty table with these columns.
    pub fn new(header: &[&str]) -> Table {
        Table { header: header.iter().map(|h| h.to_string()).collect(), rows: Vec::new() }
    }

    /// Append a row (as many cells as columns).
    pub fn row(&mut self, cells: Vec<String>) {
        debug_assert_eq!(cells.len(), self.header.len());
        self.rows.push(cells);
    }

    /// The Markdown table.
    pub fn markdown(&self) -> String {
        let line = |cells: &[String]| format!("| {} |\n", cells.join(" | "));
        let mut s = line(&self.header);
        s.push_str(&line(&vec!["---".to_string(); self.header.len()]));
        for r in &self.rows {
            s.push_str(&line(r));
        }
        s
    }

    /// The CSV text (cells holding a comma or a quote are quoted).
    pub fn csv(&self) -> String {
        let cell = |c: &String| {
            if c.contains([',', '"']) { format!("\"{}\"", c.replace('"', "\"\"")) } else { c.clone() }
        };
        let line = |cells: &[String]| cells.iter().map(cell).collect::<Vec<_>>().join(",") + "\n";
        let mut s = line(&self.header);
        for r in &self.rows {
            s.push_str(&line(r));
        }
        s
    }

    /// Write `DIR/NAME.csv` and return the Markdown.
    pub fn save_csv(&self, dir: &Path, name: &str) -> Result<String> {
        write(&dir.join(format!("{name}.csv")), self.csv())?;
        Ok(self.markdown())
    }
}

/// sAP5 / 10 / 15 as one cell.
pub fn saps(s: &milsd_eval::Summary) -> String {
    format!("{:.1} / {:.1} / {:.1}", s.sap5, s.sap10, s.sap15)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markdown_and_csv() {
        let mut t = Table::new(&["model", "sAP"]);
        t.row(vec!["v6, int8".into(), "1.0".into()]);
        assert_eq!(t.markdown(), "| model | sAP |\n| --- | --- |\n| v6, int8 | 1.0 |\n");
        assert_eq!(t.csv(), "model,sAP\n\"v6, int8\",1.0\n");
    }
}
