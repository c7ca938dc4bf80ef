//! A tune's runs as a study's columns, so that its generations ride shards as a sweep's runs do
//! ([`crate::sweep::StudyColumns`]): its bases once (the base, each scenario, each again with the
//! reference's controller), and per run the index of its base, the values its member drew and
//! its candidate's tuned values, NaN where a run sets nothing. A league's cells share one set of
//! bases and columns ([`StudyColumnsBuilder`]), each cell with its own [`TuneColumns`].
//!
//! What a run's row gives back is the spec the tune plans for it ([`TunePlan::run`],
//! [`TunePlan::reference_run`]) but for its name, which is its base's.

use serde_json::Value;

use super::study::RowRun;
use super::{Member, TunePlan};
use crate::sweep::StudyColumns;

/// The bases and columns of one study, each kept once however many tunes use it.
#[derive(Debug, Default)]
pub struct StudyColumnsBuilder {
    bases: Vec<Value>,
    columns: Vec<Vec<String>>,
}

impl StudyColumnsBuilder {
    fn base(&mut self, spec: Value) -> usize {
        match self.bases.iter().position(|b| *b == spec) {
            Some(k) => k,
            None => {
                self.bases.push(spec);
                self.bases.len() - 1
            }
        }
    }

    fn column(&mut self, pointers: &[String]) -> usize {
        match self.columns.iter().position(|c| c == pointers) {
            Some(k) => k,
            None => {
                self.columns.push(pointers.to_vec());
                self.columns.len() - 1
            }
        }
    }

    /// The study's columns.
    pub fn finish(self) -> StudyColumns {
        let base = self.bases.first().cloned().unwrap_or(Value::Null);
        StudyColumns { base, columns: self.columns, bases: self.bases }
    }
}

/// Where one tune's runs go in a study's columns.
#[derive(Debug, Clone)]
pub struct TuneColumns {
    /// Per member base (0: the tune's base, 1 + i: scenario i), the study's base index; then
    /// the same with the reference's controller (when the tune has a reference).
    bases: Vec<usize>,
    /// Per drawn pointer, its column.
    drawn: Vec<(String, usize)>,
    /// Per tuned dimension, its column.
    tuned: Vec<usize>,
    /// Values per run in the study.
    width: usize,
}

impl TunePlan {
    /// The specs this tune's members start from: its base, then each scenario's.
    fn member_bases(&self) -> Vec<Value> {
        let scenarios = self.members.iter().filter(|m| m.base > 0).map(|m| m.spec.clone());
        std::iter::once(self.base.clone()).chain(scenarios).collect()
    }

    /// Run `index`'s member, and whether the run is the reference's.
    pub fn member_at(&self, index: usize) -> Option<(&Member, bool)> {
        let references = self.reference_runs();
        if index < references {
            return Some((&self.members[index], true));
        }
        let layout = self.validation_layout();
        if index < layout.best_held_out {
            return Some((&self.members[(index - references) % self.members.len()], false));
        }
        let (set, from) = if index < layout.base_held_out {
            (&self.held_out, layout.best_held_out)
        } else if index < layout.base_training {
            (&self.held_out, layout.base_held_out)
        } else if index < layout.best_shifted {
            (&self.members, layout.base_training)
        } else if index < layout.base_shifted {
            (&self.shifted, layout.best_shifted)
        } else {
            (&self.shifted, layout.base_shifted)
        };
        set.get(index - from).map(|m| (m, false))
    }

    /// This tune's bases and columns, added to `study`'s.
    pub fn columns_in(&self, study: &mut StudyColumnsBuilder) -> TuneColumns {
        let plain = self.member_bases();
        let mut bases: Vec<usize> = plain.iter().map(|b| study.base(b.clone())).collect();
        if let Some(reference) = &self.spec.reference {
            let controller = serde_json::to_value(&reference.controller).expect("controllers serialise");
            for mut b in plain {
                b["controller"] = controller.clone();
                bases.push(study.base(b));
            }
        }
        let mut drawn: Vec<(String, usize)> = Vec::new();
        for member in self.members.iter().chain(&self.held_out).chain(&self.shifted) {
            for d in &member.drawn {
                if !drawn.iter().any(|(p, _)| *p == d.pointer) {
                    drawn.push((d.pointer.clone(), study.column(std::slice::from_ref(&d.pointer))));
                }
            }
        }
        // After the drawn columns: a tuned value is set after its member's draws, as a run's spec is.
        let tuned = self.dimensions.iter().map(|d| study.column(&d.pointers)).collect();
        TuneColumns { bases, drawn, tuned, width: 0 }
    }

    /// This tune alone as a study's columns, and where its runs go in them.
    pub fn study_columns(&self) -> (StudyColumns, TuneColumns) {
        let mut study = StudyColumnsBuilder::default();
        let tune = self.columns_in(&mut study);
        let columns = study.finish();
        (columns.clone(), tune.within(&columns))
    }
}

impl TuneColumns {
    /// These columns, once the study's are complete.
    pub fn within(mut self, study: &StudyColumns) -> Self {
        self.width = study.width();
        self
    }

    /// The row of `run` of `plan` (its index in the tune): its base, its draws, its tuned
    /// values, NaN in every other column.
    pub fn row(&self, plan: &TunePlan, run: &RowRun) -> Vec<f64> {
        let mut row = vec![f64::NAN; self.width];
        let Some((member, reference)) = plan.member_at(run.index) else { return row };
        let which = if reference { self.bases.len() / 2 + member.base } else { member.base };
        row[0] = self.bases[which] as f64;
        for d in &member.drawn {
            // The reference's controller replaces the member's: a draw into it is not run.
            if reference && (d.pointer == "/controller" || d.pointer.starts_with("/controller/")) {
                continue;
            }
            if let Some((_, column)) = self.drawn.iter().find(|(p, _)| *p == d.pointer) {
                row[1 + column] = d.value;
            }
        }
        if !reference {
            for (column, value) in self.tuned.iter().zip(&run.tuned) {
                row[1 + column] = *value;
            }
        }
        row
    }
}

/// A spec as JSON without its name: what a run read back from its row must equal (a run on
/// shards is named by its base).
#[cfg(test)]
pub(crate) fn without_name(spec: &crate::spec::SimulationSpec) -> Value {
    let mut v = serde_json::to_value(spec).expect("a spec serialises");
    v.as_object_mut().expect("a spec is an object").remove("name");
    v
}
