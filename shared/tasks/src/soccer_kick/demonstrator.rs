//! The scripted demonstrator: [`SoccerKickDemonstrator`], a set-up-wait-kick script with gains
//! [`KickGains`], acting on the critic observation.

use super::{
    BALL_RADIUS, CONTROL_DT, CRITIC_OBS_DIM, GOAL_HALF_WIDTH, GOAL_X, KEEPER_HALF_EXTENTS,
    KEEPER_RANGE, KEEPER_X, KICKED_SPEED, MAX_LINEAR_SPEED, MAX_YAW_RATE, PADDLE_HALF_EXTENTS,
    PADDLE_HOME, critic_idx, policy_idx,
};
use crate::common::sanitize;
use crate::{Demonstrator, Observation};

/// Gains and settings of the scripted demonstrator.
#[derive(Debug, Clone, PartialEq)]
pub struct KickGains {
    /// Paddle velocity per metre of position error while setting up [1/s].
    pub k_pos: f32,
    /// Yaw rate per radian of yaw error [1/s].
    pub k_yaw: f32,
    /// Fastest paddle speed while setting up [m/s].
    pub setup_speed: f32,
    /// Gap between the paddle face and the ball's surface in the set-up pose [m].
    pub backoff: f32,
    /// The set-up pose is reached within this distance [m] ...
    pub pos_tolerance: f32,
    /// ... and this yaw error [rad].
    pub yaw_tolerance: f32,
    /// Paddle speed of the kick [m/s].
    pub kick_speed: f32,
    /// Mean speed of the kicked ball up to the keeper's line, for the arrival time [m/s].
    pub ball_speed: f32,
    /// The aim is this far inside a post, beyond the ball's radius [m].
    pub aim_inset: f32,
    /// Least predicted gap between ball and keeper at the keeper's line for a kick [m].
    pub clearance: f32,
    /// Predict the keeper this many control steps further ahead (0: act as if the
    /// observation were current; the observation delay compensates it).
    pub lead_steps: usize,
}

impl Default for KickGains {
    fn default() -> Self {
        Self {
            k_pos: 4.0,
            k_yaw: 4.0,
            setup_speed: 0.6,
            backoff: 0.04,
            pos_tolerance: 0.006,
            yaw_tolerance: 0.04,
            kick_speed: 1.0,
            ball_speed: 1.06,
            aim_inset: 0.015,
            clearance: 0.05,
            lead_steps: 0,
        }
    }
}

/// Where the script is in its episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Moving the paddle to the set-up pose behind the ball, facing the aim.
    SetUp,
    /// Holding the set-up pose until the kick is on time.
    Wait,
    /// Driving the paddle through the ball along the aim.
    Kick,
    /// The ball is away: the paddle stands still.
    Done,
}

/// What the script has learned about the keeper's motion from the observations so far: whether
/// it sweeps (and its speed and pause at the ends) or swings as a sinusoid (and its frequency).
#[derive(Debug, Clone, Copy, PartialEq)]
struct KeeperModel {
    /// Observations seen this episode (the script's clock, one per control step).
    seen: usize,
    /// The previous observation: its clock, keeper y and velocity.
    prev: Option<(usize, f32, f32)>,
    /// The last observation of a moving keeper: its clock, y and velocity.
    last_moving: Option<(usize, f32, f32)>,
    /// The keeper stood still at an end from this time (clock units, fractional), if it stands.
    standing_since: Option<f32>,
    /// Speed of the constant-speed moves [m/s], once seen.
    sweep_speed: Option<f32>,
    /// Standing time at the ends [s], once a turn has been seen.
    pause: Option<f32>,
    /// Angular frequency, once the motion has been seen to be a sinusoid [rad/s].
    omega: Option<f32>,
}

/// Below this the keeper is standing still [m/s].
const KEEPER_MOVING: f32 = 0.05;

impl KeeperModel {
    fn new() -> Self {
        Self {
            seen: 0,
            prev: None,
            last_moving: None,
            standing_since: None,
            sweep_speed: None,
            pause: None,
            omega: None,
        }
    }

    /// Whether the model predicts the keeper: a sinusoid's frequency, or a sweep's speed and
    /// pause, is known.
    fn known(&self) -> bool {
        self.omega.is_some() || (self.sweep_speed.is_some() && self.pause.is_some())
    }

    /// Updates the model with an observation of the keeper's position and velocity.
    fn observe(&mut self, y: f32, vy: f32) {
        let now = self.seen;
        self.seen += 1;
        let a = KEEPER_RANGE;
        let moving = vy.abs() > KEEPER_MOVING;
        if let Some((_, py, pv)) = self.prev {
            let both_moving = moving && pv.abs() > KEEPER_MOVING;
            if both_moving && pv.signum() == vy.signum() {
                let dv = (vy - pv).abs();
                // A sinusoid's velocity changes smoothly; a sweep's stays while it moves.
                let span = a * a - y * y;
                if dv > 1e-3 && y.abs() < 0.9 * a && span > 0.0 {
                    self.omega = Some(vy.abs() / span.sqrt());
                } else if dv < 1e-5 && self.omega.is_none() {
                    self.sweep_speed = Some(vy.abs());
                }
            } else if both_moving && self.omega.is_none() {
                // Turned between two observations without standing: no pause.
                self.pause = Some(0.0);
            } else if !moving && pv.abs() > KEEPER_MOVING {
                // Came to a stand at an end: when it arrived there.
                let speed = pv.abs();
                let arrived = (now - 1) as f32 + (a - py.abs()) / speed / CONTROL_DT;
                self.standing_since = Some(arrived.min(now as f32));
            } else if moving && pv.abs() <= KEEPER_MOVING {
                // Left an end: the pause is the time it stood there.
                if let Some(since) = self.standing_since.take() {
                    let left = now as f32 - (a - y.abs()) / vy.abs() / CONTROL_DT;
                    self.pause = Some(((left - since) * CONTROL_DT).max(0.0));
                }
            }
        }
        if moving {
            self.last_moving = Some((now, y, vy));
        }
        self.prev = Some((now, y, vy));
    }

    /// The keeper's y `t` seconds after the latest observation, of position `y` and velocity
    /// `vy` (None while the model does not know the motion).
    fn predict(&self, y: f32, vy: f32, t: f32) -> Option<f32> {
        let a = KEEPER_RANGE;
        if let Some(w) = self.omega {
            // y = -a cos(phi), vy = a w sin(phi).
            let phi = (vy / (a * w)).atan2(-y / a);
            return Some(-a * (phi + w * t).cos());
        }
        let (speed, pause) = (self.sweep_speed?, self.pause?);
        // A sweep: straight on at its speed to an end, stand there for the pause, turn.
        let (mut y, mut dir, mut stand, mut t) = if vy.abs() > KEEPER_MOVING {
            (y, vy.signum(), 0.0, t)
        } else {
            let stood = self
                .standing_since
                .map_or(0.0, |since| ((self.seen - 1) as f32 - since) * CONTROL_DT);
            (y.signum() * a, -y.signum(), (pause - stood).max(0.0), t)
        };
        for _ in 0..64 {
            if t <= stand {
                return Some(y);
            }
            t -= stand;
            let to_end = (a - dir * y).max(0.0) / speed;
            if t <= to_end {
                return Some(y + dir * speed * t);
            }
            t -= to_end;
            y = dir * a;
            dir = -dir;
            stand = pause;
        }
        Some(y)
    }
}

/// Scripted controller. It learns the keeper's motion from consecutive observations (a
/// sweep's speed and its pause at the ends, timed from when it stopped and left; or a
/// sinusoid's frequency) and kicks only once it knows it. Where: of the two corners of the goal
/// (inset by the ball's radius and [`KickGains::aim_inset`]) it aims at the one whose first
/// on-time kick after the set-up comes soonest (until the motion is known, at the corner on the
/// ball's side). It sets the paddle up behind the ball facing the aim (P control on position
/// and yaw), and waits. When: it kicks (the paddle at [`KickGains::kick_speed`] along the aim)
/// once the predicted gap between ball and keeper when the ball reaches the keeper's line is at
/// least [`KickGains::clearance`] and would not grow by waiting a step, i.e. the ball arrives
/// as the keeper reaches the far end.
///
/// Why delay hurts it: it times the kick for the ball to meet the keeper's line when the keeper
/// is at the far end; acting on an observation d steps old, the ball arrives d steps later, when
/// a fast keeper is already back in the way (at d = 5, 167 ms, every sweep faster than about
/// 0.4 m/s). Its set-up loop (gain 4/s) stays stable under that delay, so the delayed failures
/// are the kick's timing. Measured (seeds 0..1000): 100 % success at delay 0, 28.2 % at
/// delay 5; with `lead_steps` 5, 94 % at delay 5.
#[derive(Debug, Clone)]
pub struct SoccerKickDemonstrator {
    /// Gains and settings (`Default` is the tuned set).
    pub gains: KickGains,
    phase: Phase,
    /// The aimed point's y on the goal line, once chosen [m].
    aim_y: Option<f32>,
    keeper: KeeperModel,
}

impl Default for SoccerKickDemonstrator {
    fn default() -> Self {
        Self::with_gains(KickGains::default())
    }
}

/// The state the script reads from a critic observation.
struct Seen {
    paddle: [f32; 2],
    yaw: f32,
    ball: [f32; 2],
    ball_speed: f32,
    keeper_y: f32,
    keeper_vy: f32,
}

impl Seen {
    fn read(c: &[f32]) -> Self {
        let p = policy_idx::PADDLE_POS.start;
        let b = critic_idx::BALL_POS.start;
        let v = critic_idx::BALL_VEL.start;
        Self {
            paddle: [c[p] + PADDLE_HOME[0], c[p + 1] + PADDLE_HOME[1]],
            yaw: c[policy_idx::PADDLE_YAW],
            ball: [c[b], c[b + 1]],
            ball_speed: c[v].hypot(c[v + 1]),
            keeper_y: c[critic_idx::KEEPER_Y],
            keeper_vy: c[critic_idx::KEEPER_VY],
        }
    }
}

impl SoccerKickDemonstrator {
    /// A demonstrator with custom gains.
    pub fn with_gains(gains: KickGains) -> Self {
        Self {
            gains,
            phase: Phase::SetUp,
            aim_y: None,
            keeper: KeeperModel::new(),
        }
    }

    /// y of the aim point in the corner on `side` (+1 or -1) [m].
    fn corner(&self, side: f32) -> f32 {
        side * (GOAL_HALF_WIDTH - BALL_RADIUS - self.gains.aim_inset)
    }

    /// Unit vector from the ball to the aim point, and where the ball's path along it meets the
    /// keeper's face: the distance there [m] and its y [m].
    fn aim_line(&self, ball: [f32; 2], aim_y: f32) -> ([f32; 2], f32, f32) {
        let (dx, dy) = (GOAL_X - ball[0], aim_y - ball[1]);
        let n = dx.hypot(dy).max(1e-6);
        let u = [dx / n, dy / n];
        let face_x = KEEPER_X - KEEPER_HALF_EXTENTS[0] - BALL_RADIUS;
        let along = ((face_x - ball[0]) / u[0].max(1e-3)).max(0.0);
        (u, along, ball[1] + u[1] * along)
    }

    /// The predicted gap between ball and keeper [m] when the ball, kicked `wait` seconds from
    /// now with the paddle face `gap` metres behind it, reaches the keeper's line.
    fn clearance(&self, s: &Seen, aim_y: f32, gap: f32, wait: f32) -> Option<f32> {
        let g = &self.gains;
        let (_, along, line_y) = self.aim_line(s.ball, aim_y);
        let arrival = wait
            + gap.max(0.0) / g.kick_speed
            + along / g.ball_speed
            + g.lead_steps as f32 * CONTROL_DT;
        let keeper = self.keeper.predict(s.keeper_y, s.keeper_vy, arrival)?;
        Some((keeper - line_y).abs() - (KEEPER_HALF_EXTENTS[1] + BALL_RADIUS))
    }

    /// Whether a kick `wait` seconds from now is on time: the predicted gap is enough and would
    /// not grow by waiting one more step.
    fn on_time(&self, s: &Seen, aim_y: f32, gap: f32, wait: f32) -> bool {
        let now = self.clearance(s, aim_y, gap, wait);
        let later = self.clearance(s, aim_y, gap, wait + CONTROL_DT);
        matches!((now, later), (Some(now), Some(later)) if now >= self.gains.clearance && now >= later)
    }

    /// The set-up pose for `aim_y`: paddle centre (x, y) [m] and yaw [rad].
    fn setup_pose(&self, ball: [f32; 2], aim_y: f32) -> ([f32; 2], f32) {
        let (u, _, _) = self.aim_line(ball, aim_y);
        let back = BALL_RADIUS + PADDLE_HALF_EXTENTS[0] + self.gains.backoff;
        (
            [ball[0] - u[0] * back, ball[1] - u[1] * back],
            u[1].atan2(u[0]),
        )
    }

    /// The corner to aim at once the keeper's motion is known: the one whose first on-time kick
    /// after the set-up comes soonest (None while the motion is unknown).
    fn choose_corner(&self, s: &Seen) -> Option<f32> {
        if !self.keeper.known() {
            return None;
        }
        let first_kick = |side: f32| {
            let aim_y = self.corner(side);
            let (pose, _) = self.setup_pose(s.ball, aim_y);
            let travel = (pose[0] - s.paddle[0]).hypot(pose[1] - s.paddle[1]);
            let ready = (travel / self.gains.setup_speed / CONTROL_DT).ceil() as usize + 6;
            (ready..ready + 120)
                .find(|&w| self.on_time(s, aim_y, self.gains.backoff, w as f32 * CONTROL_DT))
                .unwrap_or(usize::MAX)
        };
        let side = if first_kick(1.0) <= first_kick(-1.0) {
            1.0
        } else {
            -1.0
        };
        Some(self.corner(side))
    }
}

impl Demonstrator for SoccerKickDemonstrator {
    fn reset(&mut self) {
        self.phase = Phase::SetUp;
        self.aim_y = None;
        self.keeper = KeeperModel::new();
    }

    fn act(&mut self, obs: &Observation) -> Vec<f32> {
        let c = &obs.critic;
        assert_eq!(
            c.len(),
            CRITIC_OBS_DIM,
            "soccer_kick demonstrator: critic observation has {} entries, expected {CRITIC_OBS_DIM}",
            c.len()
        );
        let s = Seen::read(c);
        self.keeper.observe(s.keeper_y, s.keeper_vy);
        let g = self.gains.clone();
        // Until the keeper's motion is known, set up facing the corner on the ball's side.
        if self.aim_y.is_none() {
            self.aim_y = self.choose_corner(&s);
            if self.aim_y.is_some() && self.phase == Phase::Wait {
                // Set up again, facing the chosen corner.
                self.phase = Phase::SetUp;
            }
        }
        let aim_y = self
            .aim_y
            .unwrap_or_else(|| self.corner(if s.ball[1] >= 0.0 { 1.0 } else { -1.0 }));
        let (u, _, _) = self.aim_line(s.ball, aim_y);
        let (setup, yaw_ref) = self.setup_pose(s.ball, aim_y);
        let reach = BALL_RADIUS + PADDLE_HALF_EXTENTS[0];
        let err = [setup[0] - s.paddle[0], setup[1] - s.paddle[1]];
        let yaw_err = yaw_ref - s.yaw;

        if self.phase == Phase::SetUp
            && err[0].hypot(err[1]) < g.pos_tolerance
            && yaw_err.abs() < g.yaw_tolerance
        {
            self.phase = Phase::Wait;
        }
        if self.phase == Phase::Wait {
            let gap = (s.ball[0] - s.paddle[0]) * u[0] + (s.ball[1] - s.paddle[1]) * u[1] - reach;
            if self.aim_y.is_some() && self.on_time(&s, aim_y, gap, 0.0) {
                self.phase = Phase::Kick;
            }
        }
        if self.phase == Phase::Kick && s.ball_speed > KICKED_SPEED {
            self.phase = Phase::Done;
        }

        let (v, wz) = match self.phase {
            Phase::SetUp | Phase::Wait => {
                let v = [g.k_pos * err[0], g.k_pos * err[1]];
                let n = v[0].hypot(v[1]);
                let scale = if n > g.setup_speed {
                    g.setup_speed / n
                } else {
                    1.0
                };
                ([v[0] * scale, v[1] * scale], g.k_yaw * yaw_err)
            }
            Phase::Kick => (
                [g.kick_speed * u[0], g.kick_speed * u[1]],
                g.k_yaw * yaw_err,
            ),
            Phase::Done => ([0.0, 0.0], 0.0),
        };
        let mut action = vec![
            v[0] / MAX_LINEAR_SPEED,
            v[1] / MAX_LINEAR_SPEED,
            0.0,
            0.0,
            0.0,
            wz / MAX_YAW_RATE,
            0.0,
        ];
        for x in &mut action {
            *x = sanitize(*x).clamp(-1.0, 1.0);
        }
        action
    }
}
