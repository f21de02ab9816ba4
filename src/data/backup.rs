//! Graph back-ups of a sampler that runs stage by stage (the data generator's sequential
//! sampler; the staged model seeds of `runtime::staged` can share it): when a stage stays
//! infeasible, the constraints it leaves violated name the earlier stages whose outputs
//! they read, and the sampler goes back to the nearest of them, since that stage's draw,
//! not the failing one's, may be what cannot work.

use std::collections::BTreeMap;
use std::ops::Range;

use crate::features::Features;

/// Per constraint, the stages whose sampled columns it reads.
#[derive(Debug, Clone, Default)]
pub struct Culprits {
    /// Constraint name -> stage indices, ascending.
    stages_read: BTreeMap<String, Vec<usize>>,
}

impl Culprits {
    /// `stage_columns[s]`: the columns of x that stage `s` samples (for a learned model,
    /// each module's output slices; for the sequential sampler, its stage's variables).
    pub fn new(features: &Features, stage_columns: &[Vec<Range<usize>>]) -> Culprits {
        let stage_of = |col: usize| {
            stage_columns
                .iter()
                .position(|ranges| ranges.iter().any(|r| r.contains(&col)))
        };
        let stages_read = features
            .problem()
            .constraints
            .iter()
            .enumerate()
            .map(|(c, con)| {
                let mut stages: Vec<usize> = features
                    .columns(c)
                    .into_iter()
                    .filter_map(stage_of)
                    .collect();
                stages.sort_unstable();
                stages.dedup();
                (con.name.clone(), stages)
            })
            .collect();
        Culprits { stages_read }
    }

    /// The stages (ascending) whose outputs constraint `name` reads; empty for an unknown name.
    pub fn stages_read(&self, name: &str) -> &[usize] {
        self.stages_read.get(name).map_or(&[], Vec::as_slice)
    }

    /// The stages before `stage` whose outputs the `violated` constraints read, nearest
    /// (latest) first, each once.
    pub fn before<'n>(
        &self,
        stage: usize,
        violated: impl IntoIterator<Item = &'n str>,
    ) -> Vec<usize> {
        let mut out: Vec<usize> = violated
            .into_iter()
            .flat_map(|name| self.stages_read(name).iter().copied())
            .filter(|&s| s < stage)
            .collect();
        out.sort_unstable_by(|a, b| b.cmp(a));
        out.dedup();
        out
    }
}

/// The back-ups of one attempt: at most `bound` in all, and the k-th back-up from a stage
/// goes to its k-th culprit (so repeated failures of one stage reach further up).
#[derive(Debug, Clone)]
pub struct Backups {
    left: usize,
    /// Back-ups taken from each stage so far.
    from_stage: Vec<usize>,
}

impl Backups {
    /// A fresh attempt over `stages` stages with at most `bound` back-ups.
    pub fn new(stages: usize, bound: usize) -> Backups {
        Backups {
            left: bound,
            from_stage: vec![0; stages],
        }
    }

    /// Where a failed `stage` goes back to, given its culprits nearest first
    /// ([`Culprits::before`]); `None` once the bound is spent or the stage has already backed
    /// up to each of its culprits (the attempt then stops or goes on, as the caller decides).
    pub fn next(&mut self, stage: usize, culprits: &[usize]) -> Option<usize> {
        let taken = self.from_stage.get_mut(stage)?;
        let &target = culprits.get(*taken)?;
        if self.left == 0 {
            return None;
        }
        self.left -= 1;
        *taken += 1;
        Some(target)
    }

    /// Back-ups taken in this attempt.
    pub fn taken(&self) -> usize {
        self.from_stage.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kth_backup_from_a_stage_goes_to_its_kth_culprit_within_the_bound() {
        let mut b = Backups::new(5, 3);
        assert_eq!(b.next(4, &[3, 1]), Some(3));
        assert_eq!(b.next(4, &[3, 1]), Some(1));
        // stage 4 has no third culprit
        assert_eq!(b.next(4, &[3, 1]), None);
        assert_eq!(b.next(2, &[0]), Some(0));
        // the bound of 3 is spent
        assert_eq!(b.next(3, &[2]), None);
        assert_eq!(b.taken(), 3);
        assert_eq!(Backups::new(2, 0).next(1, &[0]), None);
    }
}
