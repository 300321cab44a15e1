//! The balls-and-paddle domains (paper §4.1): Column-Balls, Diagonal-Balls and Multitype-Diagonal-Ball.
//!
//! One engine serves the three domains ([`Balls`]); they differ only in how balls move and respawn
//! and in what a landing is worth.
//!
//! World. A 48×48-unit square (y grows downward), rendered scaled into the frame (`width`×`height`
//! pixels, 48×48 by default, so one unit is one pixel there). Positions and velocities are `f32`.
//! - The paddle is a `paddle_width`×2 rectangle (8×2 by default) whose centre sits at y = 45: its
//!   top edge, y = 44, is the *landing line*. Every episode it starts at an x drawn uniformly from
//!   its range (our choice: the paper is silent; a fixed start under the single ball of
//!   `balls=1` would make that instance trivial and teach no relative positioning). It
//!   moves `paddle_speed` units a step (3 by default) and is clamped to the walls (its centre stays
//!   in `[paddle_width/2, 48 − paddle_width/2]`).
//! - Actions: `noop`, `left`, `right` (in that order).
//! - Balls are 4×4 discs (radius 2) moving `speed` units a step (2 by default). Each step the paddle
//!   moves first, then every ball moves by its velocity. A ball that passes the top (its centre above
//!   y = 2) is reflected there; in the diagonal domains a ball that passes a side wall (its centre
//!   outside `[2, 46]`) is reflected there too. Reflections are exact mirror images, so a ball's
//!   motion is a straight line unfolded over the walls.
//! - A ball moving down whose bottom edge reaches the landing line (its centre reaches y = 42) makes
//!   an *event*. It is *caught* when it overlaps the paddle horizontally (|ball x − paddle x| <
//!   `paddle_width`/2 + 2): it is mirrored back above the line and its vertical velocity reversed
//!   (the horizontal velocity is kept: the paddle does not steer balls). Otherwise it is *missed*
//!   and respawns at once (below).
//! - Spawning (at reset and on respawn): the centre height is uniform in `[4, 24]` (the upper half).
//!   Column-Balls: the ball keeps its column and moves straight up or down (equally likely) at
//!   `speed`. Diagonal domains: the x is uniform in `[2, 46]` and the direction makes an angle
//!   uniform in `[−60°, 60°]` with the vertical, up or down equally likely, so that |vy| ≥ `speed`/2:
//!   balls never crawl sideways forever and every ball keeps landing at least once every
//!   `160 / speed` steps (80 steps at the default speed).
//!
//! Column-Balls (`column-balls`). `balls` balls (1..=8, default 1) move straight up and down, each in
//! its own column. With `columns=fixed` (the default, the training instances) the columns are the
//! same in every episode: ball `i` of `n` sits at `x = 48 · (2i + 1) / (2n)` (1 ball: 24; 2: 12, 36;
//! 3: 8, 24, 40; 4: 6, 18, 30, 42; 5: 4.8, 14.4, 24, 33.6, 43.2), see [`fixed_column`]. With
//! `columns=random` (the test instances) each ball's column is drawn uniformly from `[2, 46]` at
//! every reset and kept for the episode (columns may coincide or overlap); with `columns=train`
//! it is drawn uniformly from the five columns the training instances use (8, 12, 24, 36, 40), a
//! test that moves no ball to a column training never showed. `paddle_start=center` starts the
//! paddle at the centre instead of a uniform x (the draw is still made, so the balls' draws are
//! those of the random-start instance with the same seed). Start heights and
//! directions are drawn at every reset in both cases. Reward: +1 for a catch, −1 for a miss, 0
//! otherwise. The episode terminates at the `events`-th event (21 by default, so the return lies in
//! `[−21, 21]`); when several balls land in the same step their events count in ball order and
//! landings after the last counted one are not scored. It is truncated at `max_steps` (5000 by
//! default: a single caught ball lands every 40 steps, so 21 events take about 840 steps).
//!
//! Diagonal-Balls (`diagonal-balls`). The same game, rules, rewards, limits and object types (the
//! same type ids, so a Column-Balls policy runs unchanged), but balls move diagonally and bounce off
//! the side walls; start positions and directions are drawn at every reset and on every respawn. It
//! has no training instances of its own: its train suite is Column-Balls' (a dynamics transfer).
//!
//! Multitype-Diagonal-Ball (`multitype-balls`). `green` green balls (default 1) and `red` red balls
//! (default 0), 0..=8 each and at least one in total, moving as in Diagonal-Balls. Rewards: +1 when
//! the paddle catches a green ball (it bounces), −1 when a green ball reaches the landing line
//! uncaught (it respawns), −1 when a red ball hits the paddle (it bounces), +1 when a red ball
//! reaches the line uncaught (it respawns). Episodes have a fixed length: they are always truncated
//! at `max_steps` (1000 by default) and never terminate.
//!
//! Why the test instances are harder. Each ball lands about once every 40 steps (Column-Balls at the
//! default speed), so with `n` balls a landing comes every 40/n steps on average while the paddle
//! needs up to ~13 steps to cross the field: more balls mean more landings close together in time
//! and far apart in space, which no policy can all catch. Random columns (Column-Balls' test) add
//! column layouts and spacings never seen in training, and the events budget is spent faster, so a
//! mistake costs a larger share of the return. Multitype's test instances have more red balls to
//! dodge while chasing more green ones. Even the oracle's return falls on the test instances
//! (`docs/results/baselines.md`).
//!
//! Drawing. Dark grey background (24, 24, 24), no grid lines; the paddle is a light grey rectangle
//! (230, 230, 230); Column/Diagonal balls are orange discs (255, 160, 32); Multitype's balls are green
//! (40, 200, 80) and red (230, 50, 50) discs. The gold objects are the paddle, then the balls in
//! index order (greens before reds), each with its [`BBox::from_world`] box.
//!
//! Oracle ([`Env::oracle_action`], reading the gold state). For every (green) ball it predicts, in
//! closed form over the unfolded straight-line motion, after how many steps and at which x the ball
//! will next land. It targets the earliest-landing ball that the paddle can still reach in time
//! (the earliest one if none can), aims at the point of that ball's catch window that is nearest the
//! next ball's landing x (when still reachable in time) and takes the action whose resulting paddle
//! position is nearest that aim (noop on ties, i.e. when within half a move). In Multitype it then
//! refuses every action after which the paddle could no longer get clear of some red ball's landing
//! point before that red ball lands, and takes the remaining action nearest the aim (or, if no action
//! is safe, the one farthest from the earliest-landing red ball). It is greedy, not optimal: with
//! many balls it drops some.
//!
//! Determinism and speed. The random draws of an episode come from one [`SmallRng`] seeded in
//! `reset(seed)` only, so an episode is a pure function of the seed and the actions. `step` and
//! `oracle_action` never allocate; balls live in a vector sized at construction.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use crate::info::FRAME_PARAMS;
use crate::{
    BBox, Domain, DomainInfo, Env, EnvError, EnvSpec, FrameSize, GoldObject, ParamDoc, Rgb, Shape, SpecError, Sprite,
    Step,
};

/// Type ids of the balls domains' objects. Column-Balls and Diagonal-Balls share `PADDLE` and
/// `BALL`; Multitype uses `PADDLE`, `GREEN_BALL` and `RED_BALL`.
pub mod types {
    /// The paddle the agent moves (every balls domain).
    pub const PADDLE: u8 = 0;
    /// A ball (Column-Balls and Diagonal-Balls).
    pub const BALL: u8 = 1;
    /// A green ball, to catch (Multitype).
    pub const GREEN_BALL: u8 = 1;
    /// A red ball, to dodge (Multitype).
    pub const RED_BALL: u8 = 2;
}

/// Side of the square world, in units.
pub const WORLD: f32 = 48.0;
/// Ball radius (balls are 4×4 discs).
pub const BALL_RADIUS: f32 = 2.0;
/// Height of the paddle.
pub const PADDLE_HEIGHT: f32 = 2.0;
/// The paddle's centre height.
pub const PADDLE_Y: f32 = 45.0;
/// The landing line: the paddle's top edge.
pub const LANDING_LINE: f32 = PADDLE_Y - PADDLE_HEIGHT * 0.5;
/// The centre height at which a ball touches the landing line.
const LAND_Y: f32 = LANDING_LINE - BALL_RADIUS;
/// Spawn heights (ball centres): the upper half.
const SPAWN_Y: (f32, f32) = (4.0, WORLD * 0.5);
/// Largest angle from the vertical of a diagonal ball's direction (60°: |vy| ≥ speed/2).
const MAX_ANGLE: f32 = std::f32::consts::FRAC_PI_3;
/// Most balls of one instance (Multitype: 8 green + 8 red).
const MAX_TOTAL_BALLS: usize = 16;
/// The oracle aims this far inside the true catch window.
const CATCH_MARGIN: f32 = 0.5;
/// The Multitype oracle keeps this much farther from red balls than the true hit distance.
const RED_MARGIN: f32 = 0.5;

const ACTIONS: &[&str] = &["noop", "left", "right"];
const BACKGROUND: Rgb = Rgb([24, 24, 24]);
const PADDLE_SPRITE: Sprite = Sprite {
    color: Rgb([230, 230, 230]),
    shape: Shape::Rect,
};
const BALL_SPRITE: Sprite = Sprite {
    color: Rgb([255, 160, 32]),
    shape: Shape::Disc,
};
const GREEN_SPRITE: Sprite = Sprite {
    color: Rgb([40, 200, 80]),
    shape: Shape::Disc,
};
const RED_SPRITE: Sprite = Sprite {
    color: Rgb([230, 50, 50]),
    shape: Shape::Disc,
};

const BALLS_PARAM: ParamDoc = ParamDoc {
    key: "balls",
    default: "1",
    doc: "number of balls, 1..=8",
};
const SPEED_PARAM: ParamDoc = ParamDoc {
    key: "speed",
    default: "2",
    doc: "ball speed in world units (1/48 of the field) per step, 0.25..=8",
};
const PADDLE_WIDTH_PARAM: ParamDoc = ParamDoc {
    key: "paddle_width",
    default: "8",
    doc: "paddle width in world units, 1..=40",
};
const PADDLE_SPEED_PARAM: ParamDoc = ParamDoc {
    key: "paddle_speed",
    default: "3",
    doc: "paddle move per left/right step in world units, 0.25..=16",
};
const EVENTS_PARAM: ParamDoc = ParamDoc {
    key: "events",
    default: "21",
    doc: "ball landings (catches + misses) after which the episode terminates, 1..=100000",
};
const MAX_STEPS_PARAM: ParamDoc = ParamDoc {
    key: "max_steps",
    default: "5000",
    doc: "steps before the episode is truncated",
};

/// The training instances of Column-Balls, also Diagonal-Balls' (a dynamics transfer).
const COLUMN_TRAIN: &[&str] = &["column-balls:balls=1", "column-balls:balls=2", "column-balls:balls=3"];

/// The static description of Column-Balls.
pub static COLUMN_BALLS: DomainInfo = DomainInfo {
    name: "column-balls",
    summary:
        "catch balls moving up and down in columns; train on 1-3 balls in fixed columns, test on 4-5 in random ones",
    action_names: ACTIONS,
    type_names: &["paddle", "ball"],
    agent_type: types::PADDLE,
    sprites: &[PADDLE_SPRITE, BALL_SPRITE],
    background: BACKGROUND,
    params: &[
        FRAME_PARAMS[0],
        FRAME_PARAMS[1],
        BALLS_PARAM,
        ParamDoc {
            key: "columns",
            default: "fixed",
            doc: "fixed (evenly spaced, the same every episode), random (uniform per ball and episode) or train (one of the training instances' columns per ball and episode)",
        },
        ParamDoc {
            key: "paddle_start",
            default: "random",
            doc: "random (uniform x at every reset) or center",
        },
        SPEED_PARAM,
        PADDLE_WIDTH_PARAM,
        PADDLE_SPEED_PARAM,
        EVENTS_PARAM,
        MAX_STEPS_PARAM,
    ],
    train_suite: COLUMN_TRAIN,
    test_suite: &[
        "column-balls:balls=4,columns=random",
        "column-balls:balls=5,columns=random",
    ],
};

/// The static description of Diagonal-Balls.
pub static DIAGONAL_BALLS: DomainInfo = DomainInfo {
    name: "diagonal-balls",
    summary:
        "catch balls moving diagonally and bouncing off the walls; zero-shot from Column-Balls' training on 4-5 balls",
    action_names: ACTIONS,
    type_names: &["paddle", "ball"],
    agent_type: types::PADDLE,
    sprites: &[PADDLE_SPRITE, BALL_SPRITE],
    background: BACKGROUND,
    params: &[
        FRAME_PARAMS[0],
        FRAME_PARAMS[1],
        BALLS_PARAM,
        SPEED_PARAM,
        PADDLE_WIDTH_PARAM,
        PADDLE_SPEED_PARAM,
        EVENTS_PARAM,
        MAX_STEPS_PARAM,
    ],
    train_suite: COLUMN_TRAIN,
    test_suite: &["diagonal-balls:balls=4", "diagonal-balls:balls=5"],
};

/// The static description of Multitype-Diagonal-Ball.
pub static MULTITYPE_BALLS: DomainInfo = DomainInfo {
    name: "multitype-balls",
    summary: "catch green balls and dodge red ones, moving diagonally; train on up to 2 green + 1 red, test on more",
    action_names: ACTIONS,
    type_names: &["paddle", "green-ball", "red-ball"],
    agent_type: types::PADDLE,
    sprites: &[PADDLE_SPRITE, GREEN_SPRITE, RED_SPRITE],
    background: BACKGROUND,
    params: &[
        FRAME_PARAMS[0],
        FRAME_PARAMS[1],
        ParamDoc {
            key: "green",
            default: "1",
            doc: "number of green balls (to catch), 0..=8; green + red >= 1",
        },
        ParamDoc {
            key: "red",
            default: "0",
            doc: "number of red balls (to dodge), 0..=8; green + red >= 1",
        },
        SPEED_PARAM,
        PADDLE_WIDTH_PARAM,
        PADDLE_SPEED_PARAM,
        ParamDoc {
            key: "max_steps",
            default: "1000",
            doc: "the fixed episode length (always truncated there)",
        },
    ],
    train_suite: &[
        "multitype-balls:green=1",
        "multitype-balls:green=1,red=1",
        "multitype-balls:green=2,red=1",
    ],
    test_suite: &["multitype-balls:green=2,red=2", "multitype-balls:green=3,red=2"],
};

/// Build a Column-Balls, Diagonal-Balls or Multitype-Diagonal-Ball instance.
pub fn make(spec: &EnvSpec) -> Result<Box<dyn Env>, SpecError> {
    Ok(Box::new(Balls::new(spec)?))
}

/// The fixed column of ball `i` of `n` (Column-Balls with `columns=fixed`): evenly spaced,
/// `48 · (2i + 1) / (2n)`.
pub fn fixed_column(i: usize, n: usize) -> f32 {
    WORLD * (2 * i + 1) as f32 / (2 * n) as f32
}

/// The distinct columns of the training instances (1, 2 and 3 balls in fixed columns), ascending:
/// what `columns=train` draws from.
pub fn train_columns() -> Vec<f32> {
    let mut columns: Vec<f32> = (1..=3).flat_map(|n| (0..n).map(move |i| fixed_column(i, n))).collect();
    columns.sort_by(f32::total_cmp);
    columns.dedup();
    columns
}

/// Where Column-Balls puts each ball's column at reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Columns {
    /// Evenly spaced, the same every episode.
    Fixed,
    /// Uniform in `[2, 46]` per ball and episode.
    Random,
    /// One of [`train_columns`] per ball and episode.
    Train,
}

/// Which of the three balls domains an instance plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// Column-Balls: vertical motion in columns.
    Column,
    /// Diagonal-Balls: diagonal motion, wall bounces.
    Diagonal,
    /// Multitype-Diagonal-Ball: green and red balls, diagonal motion.
    Multitype,
}

/// What kind of ball, which decides the reward of its landings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BallKind {
    /// A Column/Diagonal ball: +1 caught, −1 missed.
    Plain,
    /// A green Multitype ball: +1 caught, −1 missed.
    Green,
    /// A red Multitype ball: −1 caught, +1 missed.
    Red,
}

impl BallKind {
    /// The reward of one landing.
    pub fn reward(self, caught: bool) -> f32 {
        match (self, caught) {
            (BallKind::Plain | BallKind::Green, true) | (BallKind::Red, false) => 1.0,
            _ => -1.0,
        }
    }

    /// The gold type id.
    pub fn type_id(self) -> u8 {
        match self {
            BallKind::Plain => types::BALL,
            BallKind::Green => types::GREEN_BALL,
            BallKind::Red => types::RED_BALL,
        }
    }
}

/// One ball: centre and velocity in world units (per step), and its kind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ball {
    /// Centre x.
    pub x: f32,
    /// Centre y (grows downward).
    pub y: f32,
    /// Horizontal velocity (0 in Column-Balls).
    pub vx: f32,
    /// Vertical velocity (positive: falling).
    pub vy: f32,
    /// Its kind.
    pub kind: BallKind,
}

impl Ball {
    /// Move one step, mirrored off the top and the side walls; returns whether the ball now touches
    /// the landing line moving down (an event, resolved by the caller).
    fn advance(&mut self) -> bool {
        self.x += self.vx;
        self.y += self.vy;
        if self.x < BALL_RADIUS {
            self.x = 2.0 * BALL_RADIUS - self.x;
            self.vx = -self.vx;
        } else if self.x > WORLD - BALL_RADIUS {
            self.x = 2.0 * (WORLD - BALL_RADIUS) - self.x;
            self.vx = -self.vx;
        }
        if self.y < BALL_RADIUS {
            self.y = 2.0 * BALL_RADIUS - self.y;
            self.vy = -self.vy;
        }
        self.vy > 0.0 && self.y >= LAND_Y
    }

    /// Steps until this ball next touches the landing line moving down (at least 1), and its x
    /// there, from its straight-line motion unfolded over the top and side walls.
    pub fn next_landing(&self) -> (f32, f32) {
        let vy = self.vy.abs().max(1e-6);
        let dist = if self.vy > 0.0 {
            LAND_Y - self.y
        } else {
            (self.y - BALL_RADIUS) + (LAND_Y - BALL_RADIUS)
        };
        let k = (dist / vy).ceil().max(1.0);
        (k, fold_x(self.x + self.vx * k))
    }
}

/// Fold an unfolded x back into `[BALL_RADIUS, WORLD − BALL_RADIUS]` (mirror reflections).
fn fold_x(x: f32) -> f32 {
    let span = WORLD - 2.0 * BALL_RADIUS;
    let m = (x - BALL_RADIUS).rem_euclid(2.0 * span);
    BALL_RADIUS + if m <= span { m } else { 2.0 * span - m }
}

/// Draw a new start for `b` (height, direction, and x in the diagonal domains); a Column-Balls ball
/// keeps its x (its column).
fn spawn(b: &mut Ball, variant: Variant, speed: f32, rng: &mut SmallRng) {
    b.y = rng.random_range(SPAWN_Y.0..=SPAWN_Y.1);
    let down = rng.random_bool(0.5);
    match variant {
        Variant::Column => {
            b.vx = 0.0;
            b.vy = speed;
        }
        Variant::Diagonal | Variant::Multitype => {
            b.x = rng.random_range(BALL_RADIUS..=WORLD - BALL_RADIUS);
            let angle = rng.random_range(-MAX_ANGLE..=MAX_ANGLE);
            b.vx = speed * angle.sin();
            b.vy = speed * angle.cos();
        }
    }
    if !down {
        b.vy = -b.vy;
    }
}

/// A Column-Balls, Diagonal-Balls or Multitype-Diagonal-Ball instance.
pub struct Balls {
    spec: EnvSpec,
    info: &'static DomainInfo,
    variant: Variant,
    size: FrameSize,
    columns: Columns,
    /// The paddle starts at the centre (`paddle_start=center`) rather than a uniform x.
    centre_start: bool,
    speed: f32,
    paddle_width: f32,
    paddle_speed: f32,
    /// Events that terminate the episode (`u32::MAX` in Multitype: never).
    events_limit: u32,
    max_steps: u32,
    balls: Vec<Ball>,
    paddle_x: f32,
    rng: SmallRng,
    steps: u32,
    events: u32,
    running: bool,
}

impl Balls {
    /// Build from a `column-balls:...`, `diagonal-balls:...` or `multitype-balls:...` spec.
    pub fn new(spec: &EnvSpec) -> Result<Self, SpecError> {
        let (variant, info) = match spec.domain() {
            Domain::ColumnBalls => (Variant::Column, &COLUMN_BALLS),
            Domain::DiagonalBalls => (Variant::Diagonal, &DIAGONAL_BALLS),
            Domain::MultitypeBalls => (Variant::Multitype, &MULTITYPE_BALLS),
            other => {
                return Err(SpecError::Malformed {
                    spec: spec.to_string(),
                    reason: format!("`{}` is not a balls domain", other.name()),
                })
            }
        };
        let p = spec.params();
        let size = p.frame_size()?;
        let speed = p.float("speed", 2.0, 0.25, 8.0)?;
        let paddle_width = p.float("paddle_width", 8.0, 1.0, 40.0)?;
        let paddle_speed = p.float("paddle_speed", 3.0, 0.25, 16.0)?;
        let plain = |kind| Ball {
            x: WORLD * 0.5,
            y: SPAWN_Y.0,
            vx: 0.0,
            vy: speed,
            kind,
        };
        let centre_start = p.choice("paddle_start", 0, &["random", "center"])? == 1;
        let (balls, columns, events_limit, max_steps) = match variant {
            Variant::Column | Variant::Diagonal => {
                let n = p.int("balls", 1, 1, 8)? as usize;
                let columns = match p.choice("columns", 0, &["fixed", "random", "train"])? {
                    1 => Columns::Random,
                    2 => Columns::Train,
                    _ => Columns::Fixed,
                };
                let events = p.int("events", 21, 1, 100_000)? as u32;
                let max_steps = p.int("max_steps", 5000, 1, 10_000_000)? as u32;
                (vec![plain(BallKind::Plain); n], columns, events, max_steps)
            }
            Variant::Multitype => {
                let green = p.int("green", 1, 0, 8)? as usize;
                let red = p.int("red", 0, 0, 8)? as usize;
                if green + red == 0 {
                    return Err(p.reject("green", "0..=8 green balls with at least one ball (green + red >= 1)"));
                }
                let max_steps = p.int("max_steps", 1000, 1, 10_000_000)? as u32;
                let mut balls = vec![plain(BallKind::Green); green];
                balls.extend(std::iter::repeat_n(plain(BallKind::Red), red));
                (balls, Columns::Fixed, u32::MAX, max_steps)
            }
        };
        debug_assert!(balls.len() <= MAX_TOTAL_BALLS);
        let mut env = Self {
            spec: spec.clone(),
            info,
            variant,
            size,
            columns,
            centre_start,
            speed,
            paddle_width,
            paddle_speed,
            events_limit,
            max_steps,
            balls,
            paddle_x: WORLD * 0.5,
            rng: SmallRng::seed_from_u64(0),
            steps: 0,
            events: 0,
            running: false,
        };
        // A well-defined (seed 0) state before the first reset, for `objects`; stepping still errors.
        env.reset(0).expect("a built-in domain's reset cannot fail");
        env.running = false;
        Ok(env)
    }

    /// Which balls domain this is.
    pub fn variant(&self) -> Variant {
        self.variant
    }

    /// The paddle's centre x in world units.
    pub fn paddle_x(&self) -> f32 {
        self.paddle_x
    }

    /// The balls, in gold-object order.
    pub fn balls(&self) -> &[Ball] {
        &self.balls
    }

    /// Ball events (landings, caught or missed) counted so far in this episode.
    pub fn events(&self) -> u32 {
        self.events
    }

    fn paddle_range(&self) -> (f32, f32) {
        let half = self.paddle_width * 0.5;
        (half, WORLD - half)
    }

    fn moved(&self, action: usize) -> f32 {
        let dir = match action {
            1 => -1.0,
            2 => 1.0,
            _ => 0.0,
        };
        let (lo, hi) = self.paddle_range();
        (self.paddle_x + dir * self.paddle_speed).clamp(lo, hi)
    }

    /// Where the oracle wants the paddle: inside the catch window of the earliest-landing reachable
    /// ball of `kind` (the earliest one if none is reachable), as near as possible to the next one's
    /// landing x. `None` when there is no such ball.
    fn chase_aim(&self, kind: BallKind) -> Option<f32> {
        let mut land = [(0.0f32, 0.0f32); MAX_TOTAL_BALLS];
        let mut n = 0;
        for b in self.balls.iter().filter(|b| b.kind == kind) {
            land[n] = b.next_landing();
            n += 1;
        }
        if n == 0 {
            return None;
        }
        let land = &mut land[..n];
        land.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        let px = self.paddle_x;
        let ps = self.paddle_speed;
        let hc = (self.paddle_width * 0.5 + BALL_RADIUS - CATCH_MARGIN).max(0.25);
        let reachable = |&(t, x): &(f32, f32)| ((x - px).abs() - hc).max(0.0) <= ps * t;
        let ti = land.iter().position(reachable).unwrap_or(0);
        let (t, lx) = land[ti];
        // Aim far enough inside the window that the nearest-position action lands inside it.
        let inset = (ps * 0.5).min(hc);
        let (lo, hi) = (lx - hc + inset, lx + hc - inset);
        let mut aim = px.clamp(lo, hi);
        if let Some(&(_, x2)) = land.get(ti + 1) {
            let toward_next = x2.clamp(lo, hi);
            if (toward_next - px).abs() <= ps * t {
                aim = toward_next;
            }
        }
        let (pmin, pmax) = self.paddle_range();
        Some(aim.clamp(pmin, pmax))
    }

    /// Whether, after `action`, the paddle can still get clear of every red ball before it lands.
    fn safe_from_red(&self, action: usize) -> bool {
        let p1 = self.moved(action);
        let (pmin, pmax) = self.paddle_range();
        let clear = self.paddle_width * 0.5 + BALL_RADIUS + RED_MARGIN;
        self.balls.iter().filter(|b| b.kind == BallKind::Red).all(|b| {
            let (k, xr) = b.next_landing();
            let more = self.paddle_speed * (k - 1.0);
            let (lo, hi) = ((p1 - more).max(pmin), (p1 + more).min(pmax));
            lo <= xr - clear || hi >= xr + clear
        })
    }
}

impl Env for Balls {
    fn info(&self) -> &'static DomainInfo {
        self.info
    }

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn frame_size(&self) -> FrameSize {
        self.size
    }

    fn reset(&mut self, seed: u64) -> Result<(), EnvError> {
        self.rng = SmallRng::seed_from_u64(seed);
        let (lo, hi) = self.paddle_range();
        self.paddle_x = self.rng.random_range(lo..=hi);
        if self.centre_start {
            self.paddle_x = WORLD * 0.5;
        }
        let n = self.balls.len();
        let train = train_columns();
        for (i, b) in self.balls.iter_mut().enumerate() {
            if self.variant == Variant::Column {
                b.x = match self.columns {
                    Columns::Random => self.rng.random_range(BALL_RADIUS..=WORLD - BALL_RADIUS),
                    Columns::Train => train[self.rng.random_range(0..train.len())],
                    Columns::Fixed => fixed_column(i, n),
                };
            }
            spawn(b, self.variant, self.speed, &mut self.rng);
        }
        self.steps = 0;
        self.events = 0;
        self.running = true;
        Ok(())
    }

    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        let domain = self.info.name;
        if !self.running {
            return Err(EnvError::NotRunning { domain });
        }
        if action >= ACTIONS.len() {
            return Err(EnvError::InvalidAction {
                domain,
                action,
                num_actions: ACTIONS.len(),
            });
        }
        self.paddle_x = self.moved(action);
        let reach = self.paddle_width * 0.5 + BALL_RADIUS;
        let mut reward = 0.0;
        for b in &mut self.balls {
            if b.advance() {
                let caught = (b.x - self.paddle_x).abs() < reach;
                if caught {
                    b.y = 2.0 * LAND_Y - b.y;
                    b.vy = -b.vy;
                } else {
                    spawn(b, self.variant, self.speed, &mut self.rng);
                }
                if self.events < self.events_limit {
                    self.events += 1;
                    reward += b.kind.reward(caught);
                }
            }
        }
        self.steps += 1;
        let terminated = self.events >= self.events_limit;
        let truncated = !terminated && self.steps >= self.max_steps;
        self.running = !(terminated || truncated);
        Ok(Step {
            reward,
            terminated,
            truncated,
        })
    }

    fn steps(&self) -> u32 {
        self.steps
    }

    fn objects(&self, out: &mut Vec<GoldObject>) {
        let world = (WORLD, WORLD);
        out.push(GoldObject::new(
            types::PADDLE,
            BBox::from_world(
                (self.paddle_x, PADDLE_Y),
                (self.paddle_width, PADDLE_HEIGHT),
                world,
                self.size,
            ),
        ));
        let d = 2.0 * BALL_RADIUS;
        for b in &self.balls {
            out.push(GoldObject::new(
                b.kind.type_id(),
                BBox::from_world((b.x, b.y), (d, d), world, self.size),
            ));
        }
    }

    fn oracle_action(&mut self) -> Option<usize> {
        Some(self.scripted_oracle())
    }
}

impl Balls {
    /// The scripted oracle's action in the current state (it reads the gold state).
    fn scripted_oracle(&mut self) -> usize {
        let chase = match self.variant {
            Variant::Column | Variant::Diagonal => BallKind::Plain,
            Variant::Multitype => BallKind::Green,
        };
        let aim = self.chase_aim(chase).unwrap_or(self.paddle_x);
        // Actions by distance of the resulting position to the aim; noop first on ties.
        let mut order = [0usize, 1, 2];
        let dist = |a: usize| (self.moved(a) - aim).abs();
        order.sort_by(|&a, &b| dist(a).total_cmp(&dist(b)));
        if self.variant != Variant::Multitype {
            return order[0];
        }
        if let Some(&a) = order.iter().find(|&&a| self.safe_from_red(a)) {
            return a;
        }
        // Nothing is safe: get as far as possible from the red ball that lands first.
        let first_red = self
            .balls
            .iter()
            .filter(|b| b.kind == BallKind::Red)
            .map(Ball::next_landing)
            .min_by(|a, b| a.0.total_cmp(&b.0));
        match first_red {
            Some((_, xr)) => {
                let away = |a: usize| (self.moved(a) - xr).abs();
                order
                    .into_iter()
                    .max_by(|&a, &b| away(a).total_cmp(&away(b)))
                    .unwrap_or(0)
            }
            None => order[0],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::baseline::{returns, Baseline, Stats};
    use crate::{make_str, Frame};

    fn balls(spec: &str) -> Balls {
        Balls::new(&EnvSpec::parse(spec).unwrap()).unwrap()
    }

    /// Put ball `i` at `(x, y)` with velocity `(vx, vy)`.
    fn place(env: &mut Balls, i: usize, (x, y): (f32, f32), (vx, vy): (f32, f32)) {
        let b = &mut env.balls[i];
        (b.x, b.y, b.vx, b.vy) = (x, y, vx, vy);
    }

    #[test]
    fn a_catch_gives_plus_one_and_the_ball_bounces_back_up() {
        for spec in ["column-balls", "diagonal-balls"] {
            let mut env = balls(spec);
            env.reset(3).unwrap();
            env.paddle_x = 24.0;
            place(&mut env, 0, (24.0, 41.0), (0.0, 2.0));
            let s = env.step(0).unwrap();
            assert_eq!((s.reward, s.done()), (1.0, false), "{spec}");
            let b = env.balls()[0];
            assert!(b.vy < 0.0 && b.y <= LAND_Y && b.y > 38.0, "{spec}: {b:?}");
            assert_eq!(env.events(), 1);
            env.step(0).unwrap();
            assert!(env.balls()[0].y < b.y, "{spec}: keeps rising");
        }
        // The catch window is the horizontal overlap: |dx| < 8/2 + 2.
        let mut env = balls("column-balls");
        env.reset(0).unwrap();
        env.paddle_x = 24.0;
        place(&mut env, 0, (29.9, 41.0), (0.0, 2.0));
        assert_eq!(env.step(0).unwrap().reward, 1.0);
    }

    #[test]
    fn a_miss_gives_minus_one_and_respawns_in_the_same_column() {
        let mut env = balls("column-balls:balls=3");
        env.reset(5).unwrap();
        env.paddle_x = 4.0;
        place(&mut env, 2, (40.0, 41.0), (0.0, 2.0));
        let s = env.step(1).unwrap();
        assert_eq!(s.reward, -1.0);
        let b = env.balls()[2];
        assert_eq!(b.x, 40.0, "keeps its column");
        assert!((SPAWN_Y.0..=SPAWN_Y.1).contains(&b.y), "{b:?}");
        assert_eq!(b.vy.abs(), 2.0);

        let mut env = balls("diagonal-balls");
        env.reset(5).unwrap();
        env.paddle_x = 4.0;
        place(&mut env, 0, (40.0, 41.0), (1.0, 1.8));
        assert_eq!(env.step(0).unwrap().reward, -1.0);
        let b = env.balls()[0];
        assert!((SPAWN_Y.0..=SPAWN_Y.1).contains(&b.y), "{b:?}");
        assert!(
            (b.vx.hypot(b.vy) - 2.0).abs() < 1e-4 && b.vy.abs() >= 1.0 - 1e-4,
            "{b:?}"
        );
    }

    #[test]
    fn balls_bounce_off_the_top_and_diagonal_ones_off_the_walls() {
        let mut env = balls("column-balls");
        env.reset(0).unwrap();
        place(&mut env, 0, (24.0, 3.0), (0.0, -2.0));
        env.step(0).unwrap();
        let b = env.balls()[0];
        assert_eq!((b.y, b.vy), (3.0, 2.0));

        let mut env = balls("diagonal-balls");
        env.reset(0).unwrap();
        place(&mut env, 0, (45.0, 20.0), (1.5, 1.0));
        env.step(0).unwrap();
        let b = env.balls()[0];
        assert!((b.x - 45.5).abs() < 1e-5 && b.vx == -1.5, "right wall: {b:?}");
        place(&mut env, 0, (3.0, 20.0), (-1.5, -1.0));
        env.step(0).unwrap();
        let b = env.balls()[0];
        assert!((b.x - 2.5).abs() < 1e-5 && b.vx == 1.5, "left wall: {b:?}");
        place(&mut env, 0, (10.0, 2.5), (1.0, -1.5));
        env.step(0).unwrap();
        let b = env.balls()[0];
        assert!((b.y - 3.0).abs() < 1e-5 && b.vy == 1.5, "top: {b:?}");
    }

    #[test]
    fn landing_prediction_matches_the_simulation() {
        for spec in [
            "diagonal-balls:balls=8",
            "column-balls:balls=8,columns=random",
            "diagonal-balls:speed=5.5",
        ] {
            let mut env = balls(spec);
            for seed in 0..50 {
                env.reset(seed).unwrap();
                for b in env.balls() {
                    let (k, x) = b.next_landing();
                    let mut c = *b;
                    let t = (1..=1000).find(|_| c.advance()).unwrap();
                    assert_eq!(t as f32, k, "{spec} seed {seed}: {b:?}");
                    assert!(
                        (c.x - x).abs() < 1e-3,
                        "{spec} seed {seed}: {b:?} lands at {} not {x}",
                        c.x
                    );
                }
            }
        }
    }

    #[test]
    fn episodes_end_after_exactly_the_events_budget() {
        for spec in [
            "column-balls:balls=5,columns=random",
            "diagonal-balls:balls=3",
            "column-balls:events=7",
        ] {
            let mut env = make_str(spec).unwrap();
            for (policy, seed) in [(Baseline::Random, 1), (Baseline::Oracle, 2)] {
                let r = crate::baseline::episode_return(env.as_mut(), policy, seed).unwrap();
                let limit = if spec.ends_with("events=7") { 7.0 } else { 21.0 };
                assert!((-limit..=limit).contains(&r), "{spec}: {r}");
            }
            let mut env = balls(spec);
            env.reset(9).unwrap();
            let mut rng = SmallRng::seed_from_u64(4);
            let last = loop {
                let s = env.step(rng.random_range(0..3)).unwrap();
                if s.done() {
                    break s;
                }
            };
            assert!(last.terminated && !last.truncated, "{spec}");
            assert_eq!(env.events(), env.events_limit, "{spec}");
            assert!(matches!(env.step(0), Err(EnvError::NotRunning { .. })));
        }
    }

    #[test]
    fn simultaneous_landings_past_the_budget_are_not_scored() {
        let mut env = balls("column-balls:balls=2,events=1");
        env.reset(0).unwrap();
        env.paddle_x = 24.0;
        place(&mut env, 0, (12.0, 41.0), (0.0, 2.0));
        place(&mut env, 1, (36.0, 41.0), (0.0, 2.0));
        let s = env.step(0).unwrap();
        assert_eq!((s.reward, s.terminated), (-1.0, true));
        assert_eq!(env.events(), 1);
    }

    #[test]
    fn step_limit_truncates_and_bad_actions_are_refused() {
        let mut env = balls("column-balls:max_steps=10");
        assert!(matches!(env.step(0), Err(EnvError::NotRunning { .. })), "before reset");
        env.reset(0).unwrap();
        assert!(matches!(
            env.step(3),
            Err(EnvError::InvalidAction {
                action: 3,
                num_actions: 3,
                ..
            })
        ));
        place(&mut env, 0, (24.0, 10.0), (0.0, -2.0));
        let mut last = None;
        for _ in 0..10 {
            last = Some(env.step(0).unwrap());
        }
        let s = last.unwrap();
        assert!(s.truncated && !s.terminated);
        assert!(matches!(env.step(0), Err(EnvError::NotRunning { .. })));
    }

    #[test]
    fn paddle_moves_and_is_clamped_to_the_walls() {
        let mut env = balls("column-balls");
        env.reset(0).unwrap();
        env.paddle_x = 24.0;
        env.step(2).unwrap();
        assert_eq!(env.paddle_x(), 27.0);
        env.step(1).unwrap();
        env.step(1).unwrap();
        assert_eq!(env.paddle_x(), 21.0);
        env.paddle_x = 5.0;
        env.step(1).unwrap();
        assert_eq!(env.paddle_x(), 4.0);
        env.paddle_x = 43.0;
        env.step(2).unwrap();
        assert_eq!(env.paddle_x(), 44.0);
    }

    #[test]
    fn multitype_reward_signs_and_fixed_length() {
        let mut env = balls("multitype-balls:green=1,red=1");
        let cases = [
            (0, true, 1.0),   // green caught
            (0, false, -1.0), // green missed
            (1, true, -1.0),  // red hits the paddle
            (1, false, 1.0),  // red reaches the floor
        ];
        for (i, caught, reward) in cases {
            env.reset(1).unwrap();
            env.paddle_x = 24.0;
            // Keep the other ball far from the line.
            place(&mut env, 1 - i, (10.0, 10.0), (1.0, -1.5));
            let x = if caught { 25.0 } else { 40.0 };
            place(&mut env, i, (x, 41.0), (0.5, 1.9));
            let s = env.step(0).unwrap();
            assert_eq!(s.reward, reward, "ball {i} caught {caught}");
            let b = env.balls()[i];
            if caught {
                assert!(b.vy < 0.0 && b.y <= LAND_Y, "bounces: {b:?}");
            } else {
                assert!((SPAWN_Y.0..=SPAWN_Y.1).contains(&b.y), "respawns: {b:?}");
            }
        }
        for spec in ["multitype-balls", "multitype-balls:green=3,red=2,max_steps=300"] {
            let mut env = make_str(spec).unwrap();
            let len = if spec.contains("300") { 300 } else { 1000 };
            for policy in [Baseline::Random, Baseline::Oracle] {
                env.reset(7).unwrap();
                let mut rng = SmallRng::seed_from_u64(7);
                let mut n = 0;
                loop {
                    let a = match policy {
                        Baseline::Oracle => env.oracle_action().unwrap(),
                        Baseline::Random => rng.random_range(0..3),
                    };
                    let s = env.step(a).unwrap();
                    n += 1;
                    assert!(!s.terminated);
                    if s.truncated {
                        break;
                    }
                }
                assert_eq!(n, len, "{spec}");
                assert_eq!(env.steps(), len);
            }
        }
    }

    #[test]
    fn train_columns_and_the_centre_start() {
        assert_eq!(train_columns(), [8.0, 12.0, 24.0, 36.0, 40.0]);
        let mut env = balls("column-balls:balls=4,columns=train,paddle_start=center");
        let mut seen = std::collections::BTreeSet::new();
        let mut objects = Vec::new();
        for seed in 0..50 {
            env.reset(seed).unwrap();
            objects.clear();
            env.objects(&mut objects);
            assert_eq!(objects[0].center[0], 24.0, "the paddle starts at the centre");
            for b in &objects[1..] {
                assert!(train_columns().contains(&b.center[0]), "{b:?}");
                seen.insert(b.center[0] as i32);
            }
        }
        assert_eq!(seen.len(), 5, "every training column is drawn: {seen:?}");
        // The centre start changes nothing else: the balls are the random-start instance's.
        let mut a = balls("column-balls:balls=3,columns=random");
        let mut b = balls("column-balls:balls=3,columns=random,paddle_start=center");
        a.reset(9).unwrap();
        b.reset(9).unwrap();
        let (mut oa, mut ob) = (Vec::new(), Vec::new());
        a.objects(&mut oa);
        b.objects(&mut ob);
        assert_eq!(oa[1..], ob[1..]);
    }

    #[test]
    fn fixed_columns_stay_put_and_random_columns_vary() {
        for n in 1..=3 {
            let mut env = balls(&format!("column-balls:balls={n}"));
            for seed in 0..20 {
                env.reset(seed).unwrap();
                let xs: Vec<f32> = env.balls().iter().map(|b| b.x).collect();
                let want: Vec<f32> = (0..n).map(|i| fixed_column(i, n)).collect();
                assert_eq!(xs, want, "balls={n} seed {seed}");
                assert!(env.balls().iter().all(|b| b.vx == 0.0 && b.vy.abs() == 2.0));
            }
        }
        assert_eq!(
            (1..=3)
                .map(|n| (0..n).map(|i| fixed_column(i, n)).collect::<Vec<_>>())
                .collect::<Vec<_>>(),
            [vec![24.0], vec![12.0, 36.0], vec![8.0, 24.0, 40.0]]
        );
        let mut env = balls("column-balls:balls=4,columns=random,events=1000");
        let mut firsts = Vec::new();
        for seed in 0..20 {
            env.reset(seed).unwrap();
            let cols: Vec<f32> = env.balls().iter().map(|b| b.x).collect();
            assert!(cols.iter().all(|x| (BALL_RADIUS..=WORLD - BALL_RADIUS).contains(x)));
            // Columns are kept for the whole episode, across misses.
            for _ in 0..200 {
                env.step(0).unwrap();
            }
            assert_eq!(env.balls().iter().map(|b| b.x).collect::<Vec<_>>(), cols);
            firsts.push(cols[0]);
        }
        firsts.sort_by(f32::total_cmp);
        firsts.dedup();
        assert!(firsts.len() > 10, "{firsts:?}");
        // Start heights and directions vary per episode even with fixed columns.
        let mut env = balls("column-balls");
        let mut starts = Vec::new();
        for seed in 0..20 {
            env.reset(seed).unwrap();
            starts.push((env.balls()[0].y, env.balls()[0].vy > 0.0));
        }
        assert!(starts.iter().any(|s| s.1) && starts.iter().any(|s| !s.1));
        starts.dedup();
        assert!(starts.len() > 10);
    }

    fn trace(env: &mut dyn Env, seed: u64, steps: usize) -> Vec<Vec<GoldObject>> {
        env.reset(seed).unwrap();
        let mut rng = SmallRng::seed_from_u64(99);
        let mut out = Vec::new();
        for _ in 0..steps {
            let mut objs = Vec::new();
            env.objects(&mut objs);
            out.push(objs);
            if env.step(rng.random_range(0..3)).unwrap().done() {
                break;
            }
        }
        out
    }

    #[test]
    fn episodes_are_pure_functions_of_seed_and_actions() {
        for spec in [
            "column-balls:balls=3",
            "column-balls:balls=5,columns=random",
            "diagonal-balls:balls=4",
            "multitype-balls:green=2,red=2",
        ] {
            let mut a = make_str(spec).unwrap();
            let mut b = make_str(spec).unwrap();
            let ta = trace(a.as_mut(), 11, 300);
            // Interleave another episode on `b` first: reset must fully re-seed.
            trace(b.as_mut(), 12, 50);
            assert_eq!(ta, trace(b.as_mut(), 11, 300), "{spec}");
            assert_ne!(ta, trace(b.as_mut(), 12, 300), "{spec}");
        }
    }

    #[test]
    fn gold_boxes_are_inside_the_frame_and_drawn_with_their_sprite() {
        for spec in [
            "column-balls:balls=5,columns=random",
            "diagonal-balls:balls=5,width=96,height=64",
            "multitype-balls:green=3,red=2",
            "multitype-balls:green=3,red=2,width=32,height=16",
        ] {
            let mut env = make_str(spec).unwrap();
            let size = env.frame_size();
            let info = env.info();
            env.reset(2).unwrap();
            let mut frame = Frame::new(size);
            let mut objs = Vec::new();
            for _ in 0..400 {
                objs.clear();
                env.objects(&mut objs);
                env.render(&mut frame);
                assert_eq!(objs[0].type_id, types::PADDLE);
                for (i, o) in objs.iter().enumerate() {
                    let b = o.bbox;
                    assert!(b.x0 >= 0.0 && b.y0 >= 0.0, "{spec}: {b:?}");
                    assert!(b.x1 <= size.width as f32 && b.y1 <= size.height as f32, "{spec}: {b:?}");
                    assert!(b.x1 > b.x0 && b.y1 > b.y0, "{spec}: {b:?}");
                    let covered = objs[i + 1..].iter().any(|p| {
                        let q = p.bbox;
                        p.type_id != o.type_id && q.x0 < b.x1 && b.x0 < q.x1 && q.y0 < b.y1 && b.y0 < q.y1
                    });
                    if !covered {
                        let [cx, cy] = o.center;
                        assert_eq!(
                            frame.pixel(cx as u32, cy as u32),
                            info.sprites[o.type_id as usize].color,
                            "{spec}: object {i} {o:?}"
                        );
                    }
                }
                let a = env.oracle_action().unwrap();
                if env.step(a).unwrap().done() {
                    env.reset(3).unwrap();
                }
            }
        }
        let mut env = balls("column-balls");
        env.paddle_x = 24.0;
        let mut objs = Vec::new();
        env.objects(&mut objs);
        let p = objs[0].bbox;
        assert_eq!(
            (p.x0, p.y0, p.x1, p.y1),
            (20.0, 44.0, 28.0, 46.0),
            "paddle box at 48x48"
        );
        assert_eq!(objs[1].bbox.x1 - objs[1].bbox.x0, 4.0, "4-px balls");
    }

    #[test]
    fn bad_specs_are_refused_with_the_value() {
        for bad in [
            "column-balls:balls=0",
            "column-balls:balls=9",
            "column-balls:columns=diagonal",
            "column-balls:speed=0",
            "column-balls:paddle_width=x",
            "diagonal-balls:events=0",
            "multitype-balls:green=0,red=0",
            "multitype-balls:red=9",
            "multitype-balls:width=40",
        ] {
            let e = Balls::new(&EnvSpec::parse(bad).unwrap()).err().unwrap();
            assert!(matches!(e, SpecError::BadValue { .. }), "{bad}: {e}");
        }
        assert!(
            EnvSpec::parse("diagonal-balls:columns=random").is_err(),
            "no columns key"
        );
        assert!(EnvSpec::parse("multitype-balls:events=3").is_err(), "no events key");
        assert!(Balls::new(&EnvSpec::parse("navigation").unwrap()).is_err());
    }

    fn suite_specs() -> Vec<EnvSpec> {
        let mut specs = Vec::new();
        for d in [Domain::ColumnBalls, Domain::DiagonalBalls, Domain::MultitypeBalls] {
            for s in d.train_suite().into_iter().chain(d.test_suite()) {
                if !specs.contains(&s) {
                    specs.push(s);
                }
            }
        }
        specs
    }

    #[test]
    fn oracle_beats_random_on_every_suite_instance() {
        for spec in suite_specs() {
            let mut env = crate::make(&spec).unwrap();
            let oracle = Stats::of(&returns(env.as_mut(), Baseline::Oracle, 12, 1000).unwrap());
            let random = Stats::of(&returns(env.as_mut(), Baseline::Random, 12, 1000).unwrap());
            assert!(
                oracle.mean > random.mean + 3.0 * (oracle.sem + random.sem).max(1.0),
                "{spec}: oracle {oracle:?} random {random:?}"
            );
            if spec.to_string() == "column-balls:balls=3" {
                assert!(oracle.mean > 10.0, "{spec}: oracle {oracle:?}");
            }
        }
    }

    #[test]
    fn domain_infos_are_consistent() {
        for info in [&COLUMN_BALLS, &DIAGONAL_BALLS, &MULTITYPE_BALLS] {
            assert_eq!(info.action_names, ["noop", "left", "right"]);
            assert_eq!(info.type_names.len(), info.sprites.len());
            let colours: Vec<Rgb> = info.sprites.iter().map(|s| s.color).collect();
            assert!(!colours.contains(&info.background));
            for (i, c) in colours.iter().enumerate() {
                assert!(!colours[i + 1..].contains(c), "{}: distinct sprite colours", info.name);
            }
            let env = make_str(info.name).unwrap();
            assert_eq!(env.info().name, info.name);
        }
        assert_eq!(COLUMN_BALLS.type_names, DIAGONAL_BALLS.type_names);
        assert_eq!(DIAGONAL_BALLS.train_suite, COLUMN_BALLS.train_suite);
    }
}
