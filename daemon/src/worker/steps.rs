//! What the worker's cell and thread ask of it (`cell::Steps`): a state stepped on the thread
//! that received it, the queue's jobs, what waits for the log, and the idle and last
//! snapshots.

use std::sync::mpsc::Receiver;

use super::cell::Steps;
use super::{Worker, pause};
use crate::job::Job;
use crate::log_state::PIPELINE;
use crate::stats::Counters;

impl Steps for Worker {
    fn may_step_here(&self) -> bool {
        self.steps_in_callback()
    }

    fn step_here(&mut self, state: Job) {
        Counters::bump(&self.shared.counters.in_callback);
        self.run_job(state);
    }

    fn handle(&mut self, job: Job) -> bool {
        self.run_job(job)
    }

    fn send_waiting(&mut self, rx: &Receiver<Job>, done: &dyn Fn()) -> bool {
        // With `power` the next states are stepped meanwhile, so that their records share
        // the next fsync.
        let mut tries = 0;
        while !self.flush() {
            if self.pipeline
                && self.pending.len() < PIPELINE
                && let Ok(job) = rx.try_recv()
            {
                let stop = self.run_job(job);
                done();
                if stop {
                    return true;
                }
                tries = 0;
                continue;
            }
            pause(&self.log, &mut tries);
        }
        false
    }

    fn idle(&mut self) {
        if self.log.broken() {
            self.log_check(None);
        } else if self.dirty {
            self.snapshot(None);
        }
    }

    fn closing(&mut self) {
        self.snapshot(None);
    }
}
