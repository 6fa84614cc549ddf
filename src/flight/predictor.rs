//! Transport-delay compensation: the state the vehicle will be in when the command computed now
//! takes effect, predicted with the vehicle model from the measured state and the commands still
//! in flight. With a round trip of D control periods, the command answering state k acts from
//! t_k + D·T, and over [t_k, t_k + D·T] the vehicle flies the previous D commands.
use super::plant::Plant;
use super::state::State;
use super::vehicle::Vehicle;

#[derive(Debug, Clone)]
pub struct Predictor {
    model: Plant,
    /// The last D commands, oldest first (a ring).
    history: Vec<[f64; 4]>,
    next: usize,
    steps_per_period: usize,
    dt: f64,
}

impl Predictor {
    /// `delay_periods` control periods of round trip; the model is integrated at `model_hz`.
    pub fn new(vehicle: &Vehicle, delay_periods: usize, period_s: f64, model_hz: f64) -> Self {
        let steps = ((period_s * model_hz).round() as usize).max(1);
        Self {
            model: Plant::new(vehicle.clone(), State::at_rest(Default::default()), false),
            history: vec![[0.0; 4]; delay_periods],
            next: 0,
            steps_per_period: steps,
            dt: period_s / steps as f64,
        }
    }

    pub fn delay_periods(&self) -> usize {
        self.history.len()
    }

    pub fn predict(&mut self, measured: &State) -> State {
        if self.history.is_empty() {
            return *measured;
        }
        self.model.set_state(*measured);
        let n = self.history.len();
        for i in 0..n {
            let cmd = self.history[(self.next + i) % n];
            for _ in 0..self.steps_per_period {
                self.model.step(&cmd, self.dt);
            }
        }
        *self.model.state()
    }

    /// `from` flown `dt` on under `command` (a lost state's stand-in).
    pub fn propagate(&mut self, from: &State, command: &[f64; 4], dt: f64) -> State {
        self.model.set_state(*from);
        let n = ((dt / self.dt).round() as usize).clamp(1, 100 * self.steps_per_period);
        let h = dt / n as f64;
        for _ in 0..n {
            self.model.step(command, h);
        }
        *self.model.state()
    }

    /// The command the motors are executing now: the oldest still in flight (None without delay).
    pub fn in_effect(&self) -> Option<&[f64; 4]> {
        self.history.get(self.next)
    }

    /// The command just sent replaced by `command` (a change between control steps).
    pub fn amend(&mut self, command: &[f64; 4]) {
        let n = self.history.len();
        if n > 0 {
            self.history[(self.next + n - 1) % n] = *command;
        }
    }

    /// The command just sent.
    pub fn record(&mut self, command: &[f64; 4]) {
        if self.history.is_empty() {
            return;
        }
        self.history[self.next] = *command;
        self.next = (self.next + 1) % self.history.len();
    }
}
