//! Pizza (paper §4.2.2): collect pizzas on a grid before reaching the goal.
//!
//! Rules. A `grid`×`grid` board (6×6 in the paper) with a robot, a goal and `pizzas` pizzas, all on
//! distinct cells drawn uniformly at random at every reset (robot, goal and pizzas alike, for
//! training and test). Each step moves the robot one cell. The step that moves the robot onto a
//! fresh pizza gives +25 and collects it: the pizza turns red (the `eaten-pizza` type) and stays on
//! the board, but cannot be collected again. The step that reaches the goal gives +5 and ends the
//! episode (terminated), whatever is left uncollected. Every other step gives −1, including steps
//! onto an eaten pizza and moves into the border. The best return is therefore a travelling
//! salesman tour over some subset of the pizzas with the goal as its fixed last node, and the goal
//! is an obstacle on the way (touching it ends the tour). An episode is cut (truncated) after
//! `max_steps` steps.
//!
//! Choices where the paper is silent:
//! - Actions: `up`, `down`, `left`, `right` (the order of Navigation's); a move into the border
//!   leaves the robot in place (and costs −1).
//! - Step limit: 100 (`max_steps`), as in Navigation. The oracle's tours on 6×6 boards are far
//!   shorter (at most 22 steps with 5 pizzas over 2000 measured episodes, 25 with 8 pizzas), so the
//!   limit never binds the oracle on the suites, while a uniform-random policy still gets long
//!   enough to find pizzas and the goal by chance. The oracle nevertheless plans for the limit
//!   exactly (below).
//! - Sizes: `pizzas` in 0..=8 (default 1; the collected set is a byte-wide mask), `grid` in 3..=12
//!   (default 6), with robot + goal + pizzas fitting on the board.
//! - Drawing: the board fills the largest square of whole cells that fits the frame, centred (8-px
//!   cells and no margin at 48×48), on a dark grey background with no grid lines. The goal is a green
//!   disc filling its cell, a fresh pizza an orange disc, an eaten pizza a red disc; the robot is a
//!   blue square inset by `max(1, cell/8)` pixels on every side (a 6×6 square in an 8-px cell; no
//!   inset for cells under 3 px).
//! - Occlusion: the robot is the only object that can share a cell with another, and only with an
//!   eaten pizza (it stands where it just ate) or with the goal (the final frame). Gold objects are
//!   listed, and so drawn, in the order goal, pizzas (by index, fresh or eaten), robot last: the robot
//!   covers the middle of the object under it, and the inset leaves that object's outer ring of
//!   pixels visible, so both stay in view. Both gold boxes are listed; the covered object's centre
//!   pixel shows the robot's colour.
//! - Oracle: exact. At the first [`Env::oracle_action`] of each episode it runs a finite-horizon
//!   backward dynamic programme over (steps remaining, robot cell, collected mask) with the real
//!   rewards, terminal goal and step limit, and stores the best action of every state (first best in
//!   action order on ties); every later call is a table look-up. The value layers are compared as
//!   they are built: once layer `h` equals layer `h − 1` (the best tours all fit in `h` steps) every
//!   later layer would be the same, so the programme stops there and layer `h` serves every larger
//!   number of remaining steps. At most `max_steps × grid² × 2^pizzas × 4` updates; in practice the
//!   layers converge after about 25 steps on 6×6 boards (36 cells × 32 masks × 25 layers × 4 actions
//!   with 5 pizzas; about 50 layers for 8 pizzas on 12×12). The buffers are kept across episodes,
//!   so neither planning after the first episode nor acting allocates.
//!   With no episode running (before the first reset, after the end) the oracle answers `up`.

use rand::{Rng, SeedableRng};

use crate::info::FRAME_PARAMS;
use crate::navigation::{grid_cell_box, MOVES};
use crate::{
    BBox, DomainInfo, Env, EnvError, EnvSpec, FrameSize, GoldObject, ParamDoc, Rgb, Shape, SpecError, Sprite, Step,
};

/// Type ids of Pizza's objects.
pub mod types {
    /// The robot the agent moves.
    pub const ROBOT: u8 = 0;
    /// The goal cell (reaching it ends the episode).
    pub const GOAL: u8 = 1;
    /// A pizza not collected yet.
    pub const PIZZA: u8 = 2;
    /// A collected pizza (red; it stays on the board and gives nothing more).
    pub const EATEN_PIZZA: u8 = 3;
}

/// The most pizzas an instance can have (the collected set is a `u8` mask).
pub const MAX_PIZZAS: usize = 8;

/// Reward of the step that collects a fresh pizza.
pub const PIZZA_REWARD: f32 = 25.0;
/// Reward of the step that reaches the goal (and ends the episode).
pub const GOAL_REWARD: f32 = 5.0;
/// Reward of every other step.
pub const STEP_REWARD: f32 = -1.0;

/// The static description of Pizza.
pub static PIZZA: DomainInfo = DomainInfo {
    name: "pizza",
    summary: "collect pizzas (+25) on a 6x6 grid before reaching the goal (+5); train on 1-2 pizzas, test on 3-5",
    action_names: &["up", "down", "left", "right"],
    type_names: &["robot", "goal", "pizza", "eaten-pizza"],
    agent_type: types::ROBOT,
    sprites: &[
        Sprite {
            color: Rgb([60, 120, 255]),
            shape: Shape::Rect,
        },
        Sprite {
            color: Rgb([40, 200, 80]),
            shape: Shape::Disc,
        },
        Sprite {
            color: Rgb([255, 170, 30]),
            shape: Shape::Disc,
        },
        Sprite {
            color: Rgb([210, 30, 30]),
            shape: Shape::Disc,
        },
    ],
    background: Rgb([24, 24, 24]),
    params: &[
        FRAME_PARAMS[0],
        FRAME_PARAMS[1],
        ParamDoc {
            key: "pizzas",
            default: "1",
            doc: "number of pizzas, 0..=8 (robot, goal and pizzas must fit on the board)",
        },
        ParamDoc {
            key: "grid",
            default: "6",
            doc: "board side in cells, 3..=12",
        },
        ParamDoc {
            key: "max_steps",
            default: "100",
            doc: "steps before the episode is truncated, 1..=1000",
        },
    ],
    train_suite: &["pizza:pizzas=1", "pizza:pizzas=2"],
    test_suite: &["pizza:pizzas=3", "pizza:pizzas=4", "pizza:pizzas=5"],
};

/// Marks a cell with no pizza in the planner's cell table.
const NO_PIZZA: u8 = u8::MAX;

/// The oracle's plan for one episode and the buffers it is built in (kept across episodes).
#[derive(Debug, Default)]
struct Planner {
    /// Whether `act` holds the plan of the current episode's layout.
    valid: bool,
    /// The cell each action leads to, `cell * 4 + action` (depends on the board only).
    next: Vec<u16>,
    /// The pizza index on each cell, or [`NO_PIZZA`].
    pizza_at: Vec<u8>,
    /// Value layer `h − 1` while layer `h` is built, by `cell * masks + mask`.
    v_prev: Vec<i32>,
    /// Value layer `h`.
    v_cur: Vec<i32>,
    /// The best action, `(h − 1) * states + cell * masks + mask` for `h` steps remaining.
    act: Vec<u8>,
    /// Number of layers in `act`; the last also serves every larger number of remaining steps.
    layers: u32,
}

/// A Pizza instance.
#[derive(Debug)]
pub struct Pizza {
    spec: EnvSpec,
    size: FrameSize,
    grid: i32,
    num_pizzas: usize,
    max_steps: u32,
    robot: (i32, i32),
    goal: (i32, i32),
    pizzas: [(i32, i32); MAX_PIZZAS],
    /// Bit `i` set once pizza `i` is collected.
    eaten: u8,
    steps: u32,
    running: bool,
    /// Cell indices, partially shuffled at each reset to draw distinct cells without allocating.
    cells: Vec<u16>,
    planner: Planner,
}

impl Pizza {
    /// Build from a `pizza:...` spec.
    pub fn new(spec: &EnvSpec) -> Result<Self, SpecError> {
        let p = spec.params();
        let size = p.frame_size()?;
        let num_pizzas = p.int("pizzas", 1, 0, MAX_PIZZAS as i64)? as usize;
        let grid = p.int("grid", 6, 3, 12)? as i32;
        let max_steps = p.int("max_steps", 100, 1, 1000)? as u32;
        let cells = (grid * grid) as usize;
        if num_pizzas + 2 > cells {
            let expected = format!(
                "at most {} pizzas on a {grid}x{grid} board (with the robot and the goal)",
                cells - 2
            );
            return Err(p.reject("pizzas", &expected));
        }
        let mut next = Vec::with_capacity(cells * MOVES.len());
        for y in 0..grid {
            for x in 0..grid {
                for (dx, dy) in MOVES {
                    let (nx, ny) = ((x + dx).clamp(0, grid - 1), (y + dy).clamp(0, grid - 1));
                    next.push((ny * grid + nx) as u16);
                }
            }
        }
        Ok(Self {
            spec: spec.clone(),
            size,
            grid,
            num_pizzas,
            max_steps,
            robot: (0, 0),
            goal: (1, 0),
            pizzas: [(0, 0); MAX_PIZZAS],
            eaten: 0,
            steps: 0,
            running: false,
            cells: (0..cells as u16).collect(),
            planner: Planner {
                next,
                pizza_at: vec![NO_PIZZA; cells],
                ..Planner::default()
            },
        })
    }

    /// The robot's cell `(x, y)`.
    pub fn robot(&self) -> (i32, i32) {
        self.robot
    }

    /// The goal's cell `(x, y)`.
    pub fn goal(&self) -> (i32, i32) {
        self.goal
    }

    /// The pizzas' cells `(x, y)`, by index (collected ones included).
    pub fn pizzas(&self) -> &[(i32, i32)] {
        &self.pizzas[..self.num_pizzas]
    }

    /// Whether pizza `i` has been collected.
    pub fn is_eaten(&self, i: usize) -> bool {
        self.eaten >> i & 1 == 1
    }

    /// The board side in cells.
    pub fn grid(&self) -> i32 {
        self.grid
    }

    /// The step limit.
    pub fn max_steps(&self) -> u32 {
        self.max_steps
    }

    fn cell_box(&self, (x, y): (i32, i32)) -> BBox {
        grid_cell_box(self.size, self.grid, x, y)
    }

    /// The robot's box: its cell inset by `max(1, cell/8)` pixels (none for cells under 3 px), so
    /// that an object under it stays partly visible.
    fn robot_box(&self) -> BBox {
        let b = self.cell_box(self.robot);
        let cell = b.x1 - b.x0;
        let inset = if cell >= 3.0 {
            (cell / 8.0).floor().max(1.0)
        } else {
            0.0
        };
        BBox {
            x0: b.x0 + inset,
            y0: b.y0 + inset,
            x1: b.x1 - inset,
            y1: b.y1 - inset,
        }
    }

    fn index(&self, (x, y): (i32, i32)) -> usize {
        (y * self.grid + x) as usize
    }

    fn position(&self, index: usize) -> (i32, i32) {
        (index as i32 % self.grid, index as i32 / self.grid)
    }

    /// Build the oracle's action table for the current layout (see the module docs).
    fn plan(&mut self) {
        let cells = (self.grid * self.grid) as usize;
        let masks = 1usize << self.num_pizzas;
        let states = cells * masks;
        let goal = self.index(self.goal);
        let pizza_cells: [usize; MAX_PIZZAS] = std::array::from_fn(|i| self.index(self.pizzas[i]));
        let pl = &mut self.planner;
        pl.pizza_at.fill(NO_PIZZA);
        for (i, &c) in pizza_cells[..self.num_pizzas].iter().enumerate() {
            pl.pizza_at[c] = i as u8;
        }
        pl.v_prev.clear();
        pl.v_prev.resize(states, 0);
        pl.v_cur.clear();
        pl.v_cur.resize(states, 0);
        pl.act.clear();
        pl.layers = 0;
        let (goal_r, pizza_r, step_r) = (GOAL_REWARD as i32, PIZZA_REWARD as i32, STEP_REWARD as i32);
        for h in 1..=self.max_steps {
            for cell in 0..cells {
                let next = &pl.next[cell * 4..cell * 4 + 4];
                for mask in 0..masks {
                    let mut best = i32::MIN;
                    let mut best_action = 0u8;
                    if cell != goal {
                        for (a, &to) in next.iter().enumerate() {
                            let to = to as usize;
                            let q = if to == goal {
                                goal_r
                            } else {
                                let p = pl.pizza_at[to];
                                if p != NO_PIZZA && mask >> p & 1 == 0 {
                                    pizza_r + pl.v_prev[to * masks + (mask | 1 << p)]
                                } else {
                                    step_r + pl.v_prev[to * masks + mask]
                                }
                            };
                            if q > best {
                                best = q;
                                best_action = a as u8;
                            }
                        }
                    } else {
                        best = 0; // never occupied while running: reaching the goal ends the episode
                    }
                    pl.v_cur[cell * masks + mask] = best;
                    pl.act.push(best_action);
                }
            }
            pl.layers = h;
            if pl.v_cur == pl.v_prev {
                break; // a fixed point of the backup: every later layer is this one
            }
            std::mem::swap(&mut pl.v_prev, &mut pl.v_cur);
        }
        pl.valid = true;
    }
}

impl Env for Pizza {
    fn info(&self) -> &'static DomainInfo {
        &PIZZA
    }

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn frame_size(&self) -> FrameSize {
        self.size
    }

    fn reset(&mut self, seed: u64) -> Result<(), EnvError> {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
        // A partial Fisher–Yates shuffle from the identity: the first 2 + pizzas cells are a uniform
        // draw of distinct cells, the same for the same seed whatever came before.
        let n = self.cells.len();
        for (i, c) in self.cells.iter_mut().enumerate() {
            *c = i as u16;
        }
        for k in 0..self.num_pizzas + 2 {
            let j = rng.random_range(k..n);
            self.cells.swap(k, j);
        }
        self.robot = self.position(self.cells[0] as usize);
        self.goal = self.position(self.cells[1] as usize);
        for i in 0..self.num_pizzas {
            self.pizzas[i] = self.position(self.cells[i + 2] as usize);
        }
        self.eaten = 0;
        self.steps = 0;
        self.running = true;
        self.planner.valid = false;
        Ok(())
    }

    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        if !self.running {
            return Err(EnvError::NotRunning { domain: PIZZA.name });
        }
        let &(dx, dy) = MOVES.get(action).ok_or(EnvError::InvalidAction {
            domain: PIZZA.name,
            action,
            num_actions: MOVES.len(),
        })?;
        self.robot = (
            (self.robot.0 + dx).clamp(0, self.grid - 1),
            (self.robot.1 + dy).clamp(0, self.grid - 1),
        );
        self.steps += 1;
        let terminated = self.robot == self.goal;
        let reward = if terminated {
            GOAL_REWARD
        } else if let Some(i) = (0..self.num_pizzas).find(|&i| self.pizzas[i] == self.robot && !self.is_eaten(i)) {
            self.eaten |= 1 << i;
            PIZZA_REWARD
        } else {
            STEP_REWARD
        };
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
        out.push(GoldObject::new(types::GOAL, self.cell_box(self.goal)));
        for (i, &p) in self.pizzas().iter().enumerate() {
            let t = if self.is_eaten(i) {
                types::EATEN_PIZZA
            } else {
                types::PIZZA
            };
            out.push(GoldObject::new(t, self.cell_box(p)));
        }
        out.push(GoldObject::new(types::ROBOT, self.robot_box()));
    }

    fn oracle_action(&mut self) -> Option<usize> {
        Some(self.scripted_oracle())
    }
}

impl Pizza {
    /// The scripted oracle's action in the current state (it reads the gold state).
    fn scripted_oracle(&mut self) -> usize {
        if !self.running {
            return 0;
        }
        if !self.planner.valid {
            self.plan();
        }
        let masks = 1usize << self.num_pizzas;
        let states = (self.grid * self.grid) as usize * masks;
        let layer = (self.max_steps - self.steps).min(self.planner.layers) as usize;
        self.planner.act[(layer - 1) * states + self.index(self.robot) * masks + self.eaten as usize] as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::baseline::{episode_return, returns, Baseline};
    use crate::navigation::toward;
    use crate::{make_str, Domain};

    fn pizza(spec: &str) -> Pizza {
        Pizza::new(&EnvSpec::parse(spec).unwrap()).unwrap()
    }

    /// Start an episode with a chosen layout (the spec's pizza count must match).
    fn place(env: &mut Pizza, robot: (i32, i32), goal: (i32, i32), pizzas: &[(i32, i32)]) {
        assert_eq!(pizzas.len(), env.num_pizzas);
        env.reset(0).unwrap();
        env.robot = robot;
        env.goal = goal;
        env.pizzas[..pizzas.len()].copy_from_slice(pizzas);
    }

    fn types_of(env: &Pizza) -> Vec<u8> {
        let mut out = Vec::new();
        env.objects(&mut out);
        out.iter().map(|o| o.type_id).collect()
    }

    /// Shortest path lengths from `from` to every cell, never passing through the goal (which
    /// ends the episode); the goal itself gets its distance.
    fn distances(env: &Pizza, from: (i32, i32)) -> Vec<u32> {
        let n = (env.grid * env.grid) as usize;
        let mut dist = vec![u32::MAX; n];
        let mut queue = std::collections::VecDeque::from([from]);
        dist[env.index(from)] = 0;
        while let Some(c) = queue.pop_front() {
            if c == env.goal {
                continue;
            }
            let d = dist[env.index(c)];
            for (dx, dy) in MOVES {
                let to = (c.0 + dx, c.1 + dy);
                if (0..env.grid).contains(&to.0) && (0..env.grid).contains(&to.1) && dist[env.index(to)] == u32::MAX {
                    dist[env.index(to)] = d + 1;
                    queue.push_back(to);
                }
            }
        }
        dist
    }

    /// The best return from the start of the current episode, by brute force: every ordering of
    /// every subset of pizzas, with shortest legs that avoid the goal, then either the goal (tour
    /// of length `L` collecting `k`: `26k + 6 − L`) or wandering to the step limit `T` (`26k − T`).
    fn brute_force(env: &Pizza) -> f64 {
        let points: Vec<(i32, i32)> = std::iter::once(env.robot).chain(env.pizzas().iter().copied()).collect();
        let dist: Vec<Vec<u32>> = points.iter().map(|&p| distances(env, p)).collect();
        let goal = env.index(env.goal);
        let pizza_idx: Vec<usize> = env.pizzas().iter().map(|&p| env.index(p)).collect();
        let t = i64::from(env.max_steps);
        fn go(at: usize, visited: u32, len: i64, k: i64, ctx: (&[Vec<u32>], &[usize], usize, i64), best: &mut i64) {
            let (dist, pizza_idx, goal, t) = ctx;
            *best = (*best).max(26 * k - t);
            let to_goal = i64::from(dist[at][goal]);
            if len + to_goal <= t {
                *best = (*best).max(26 * k + 6 - (len + to_goal));
            }
            for (j, &c) in pizza_idx.iter().enumerate() {
                let d = i64::from(dist[at][c]);
                if visited >> j & 1 == 0 && len + d <= t {
                    go(j + 1, visited | 1 << j, len + d, k + 1, ctx, best);
                }
            }
        }
        let mut best = i64::MIN;
        go(0, 0, 0, 0, (&dist, &pizza_idx, goal, t), &mut best);
        best as f64
    }

    #[test]
    fn collecting_a_pizza_gives_25_and_turns_it_red_once() {
        let mut env = pizza("pizza:pizzas=1");
        place(&mut env, (0, 0), (5, 5), &[(1, 0)]);
        assert_eq!(types_of(&env), [types::GOAL, types::PIZZA, types::ROBOT]);
        let s = env.step(3).unwrap();
        assert_eq!((s.reward, s.done()), (25.0, false));
        assert!(env.is_eaten(0));
        assert_eq!(types_of(&env), [types::GOAL, types::EATEN_PIZZA, types::ROBOT]);
        assert_eq!(env.pizzas(), [(1, 0)], "the eaten pizza stays on the board");
        assert_eq!(env.step(2).unwrap().reward, -1.0);
        let s = env.step(3).unwrap();
        assert_eq!((s.reward, s.done()), (-1.0, false), "an eaten pizza gives nothing");
        assert_eq!(types_of(&env), [types::GOAL, types::EATEN_PIZZA, types::ROBOT]);
    }

    #[test]
    fn reaching_the_goal_gives_5_and_ends() {
        let mut env = pizza("pizza:pizzas=2");
        place(&mut env, (2, 2), (2, 4), &[(0, 0), (5, 5)]);
        assert_eq!(env.step(1).unwrap().reward, -1.0);
        let s = env.step(1).unwrap();
        assert_eq!((s.reward, s.terminated, s.truncated), (5.0, true, false));
        assert!(matches!(env.step(0), Err(EnvError::NotRunning { .. })));
        assert_eq!(
            env.oracle_action().unwrap(),
            0,
            "the oracle answers without panicking after the end"
        );
    }

    #[test]
    fn walls_hold_the_robot_and_the_step_limit_truncates() {
        let mut env = pizza("pizza:pizzas=1,max_steps=5");
        assert!(
            matches!(env.step(0), Err(EnvError::NotRunning { .. })),
            "before the first reset"
        );
        place(&mut env, (0, 0), (5, 5), &[(3, 3)]);
        for action in [0, 2] {
            let s = env.step(action).unwrap();
            assert_eq!((env.robot(), s.reward, s.done()), ((0, 0), -1.0, false));
        }
        assert!(matches!(env.step(4), Err(EnvError::InvalidAction { action: 4, .. })));
        assert_eq!(env.steps(), 2, "an invalid action is not a step");
        for _ in 0..2 {
            assert!(!env.step(0).unwrap().done());
        }
        let s = env.step(0).unwrap();
        assert!(s.truncated && !s.terminated);
        assert_eq!(env.steps(), 5);
        assert!(matches!(env.step(0), Err(EnvError::NotRunning { .. })));
    }

    #[test]
    fn cells_are_distinct_resampled_and_seeded() {
        let mut env = pizza("pizza:pizzas=5");
        let mut layouts = std::collections::HashSet::new();
        for seed in 0..200 {
            env.reset(seed).unwrap();
            let mut all: Vec<(i32, i32)> = vec![env.robot(), env.goal()];
            all.extend_from_slice(env.pizzas());
            assert!(all.iter().all(|&(x, y)| (0..6).contains(&x) && (0..6).contains(&y)));
            let n = all.len();
            all.sort_unstable();
            all.dedup();
            assert_eq!(all.len(), n, "seed {seed}: cells must be distinct");
            layouts.insert((env.robot(), env.goal(), env.pizzas().to_vec()));
        }
        assert!(
            layouts.len() > 190,
            "robot, goal and pizzas are all resampled each episode"
        );

        // The same seed and actions give the same episode, whatever ran before.
        let mut a = pizza("pizza:pizzas=3");
        let mut b = pizza("pizza:pizzas=3");
        b.reset(99).unwrap();
        b.step(1).unwrap();
        a.reset(7).unwrap();
        b.reset(7).unwrap();
        for i in 0..30 {
            let (ra, rb) = (a.step(i % 4), b.step(i % 4));
            assert_eq!(ra, rb);
            assert_eq!(types_of(&a), types_of(&b));
            assert_eq!((a.robot(), a.eaten), (b.robot(), b.eaten));
            if ra.map(|s| s.done()).unwrap_or(true) {
                break;
            }
        }
    }

    #[test]
    fn oracle_goes_around_the_goal_to_a_pizza() {
        let mut env = pizza("pizza:pizzas=1,grid=3");
        place(&mut env, (0, 0), (1, 0), &[(2, 0)]);
        let mut total = 0.0;
        let mut path = Vec::new();
        loop {
            let a = env.oracle_action().unwrap();
            path.push(a);
            let s = env.step(a).unwrap();
            total += s.reward;
            if s.done() {
                break;
            }
        }
        assert_eq!(path, [1, 3, 3, 0, 2], "down, right, right, up (eat), left (goal)");
        assert_eq!(total, -3.0 + 25.0 + 5.0);
    }

    #[test]
    fn oracle_is_exact_against_brute_force() {
        let mut checked = 0;
        for grid in [3, 4, 6] {
            for pizzas in 0..=5 {
                if pizzas + 2 > grid * grid {
                    continue;
                }
                for max_steps in [3, 8, 14, 100] {
                    let mut env = pizza(&format!("pizza:grid={grid},pizzas={pizzas},max_steps={max_steps}"));
                    for seed in 0..40 {
                        env.reset(seed).unwrap();
                        let want = brute_force(&env);
                        let got = episode_return(&mut env, Baseline::Oracle, seed).unwrap();
                        assert_eq!(
                            got, want,
                            "grid {grid}, {pizzas} pizzas, max_steps {max_steps}, seed {seed}"
                        );
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 2000);
    }

    #[test]
    fn oracle_beats_random_on_every_suite_instance() {
        let d = Domain::Pizza;
        for spec in d.train_suite().into_iter().chain(d.test_suite()) {
            let mut env = crate::make(&spec).unwrap();
            let mean = |v: Vec<f64>| v.iter().sum::<f64>() / v.len() as f64;
            let oracle = mean(returns(env.as_mut(), Baseline::Oracle, 20, 1000).unwrap());
            let random = mean(returns(env.as_mut(), Baseline::Random, 20, 1000).unwrap());
            assert!(oracle > random + 10.0, "{spec}: oracle {oracle} vs random {random}");
        }
        // The largest instance plans in reasonable time too.
        let mut big = make_str("pizza:grid=12,pizzas=8").unwrap();
        let r = episode_return(big.as_mut(), Baseline::Oracle, 3).unwrap();
        assert!(r > 25.0 * 8.0 - 100.0, "{r}");
    }

    #[test]
    fn gold_centres_show_their_sprites_and_covered_objects_stay_visible() {
        let mut objects = Vec::new();
        let mut covered_seen = 0;
        for spec in [
            "pizza:pizzas=5",
            "pizza:pizzas=2,width=96,height=64",
            "pizza:pizzas=8,grid=12",
        ] {
            let mut env = make_str(spec).unwrap();
            let info = env.info();
            let size = env.frame_size();
            let mut frame = crate::Frame::new(size);
            for seed in 0..10 {
                env.reset(seed).unwrap();
                loop {
                    env.render(&mut frame);
                    objects.clear();
                    env.objects(&mut objects);
                    let robot = *objects.last().unwrap();
                    assert_eq!(robot.type_id, types::ROBOT);
                    for o in &objects {
                        let [cx, cy] = o.center;
                        let (x, y) = (cx as u32, cy as u32);
                        let (xf, yf) = (x as f32, y as f32);
                        let b = robot.bbox;
                        let under_robot =
                            o.type_id != types::ROBOT && xf >= b.x0 && xf < b.x1 && yf >= b.y0 && yf < b.y1;
                        let want = if under_robot {
                            info.sprites[0].color
                        } else {
                            info.sprites[o.type_id as usize].color
                        };
                        assert_eq!(
                            frame.pixel(x, y),
                            want,
                            "{spec} seed {seed}: type {} at {x},{y}",
                            o.type_id
                        );
                        if under_robot {
                            // The middle of the cell's top row is outside the inset robot.
                            let top = frame.pixel(x, o.bbox.y0 as u32);
                            assert_eq!(
                                top, info.sprites[o.type_id as usize].color,
                                "{spec}: covered object hidden"
                            );
                            covered_seen += 1;
                        }
                    }
                    let a = env.oracle_action().unwrap();
                    if env.step(a).unwrap().done() {
                        break;
                    }
                }
            }
        }
        assert!(covered_seen > 10, "the robot stands on eaten pizzas and the goal");
        let env = pizza("pizza");
        let b = env.cell_box((0, 0));
        assert_eq!(
            (b.x0, b.y0, b.x1, b.y1),
            (0.0, 0.0, 8.0, 8.0),
            "8-px cells, no margin at 48x48"
        );
    }

    #[test]
    fn robot_walks_with_toward_when_the_way_is_clear() {
        let mut env = pizza("pizza:pizzas=1");
        place(&mut env, (0, 5), (5, 0), &[(4, 5)]);
        let mut total = 0.0;
        while env.robot() != (4, 5) {
            total += env.step(toward(env.robot(), (4, 5))).unwrap().reward;
        }
        assert_eq!(total, -3.0 + 25.0);
    }

    #[test]
    fn bad_values_are_refused_with_the_value() {
        for bad in [
            "pizza:pizzas=9",
            "pizza:pizzas=x",
            "pizza:grid=3,pizzas=8",
            "pizza:grid=2",
            "pizza:max_steps=0",
        ] {
            let e = Pizza::new(&EnvSpec::parse(bad).unwrap()).err().unwrap();
            assert!(matches!(e, SpecError::BadValue { .. }), "{bad}: {e}");
        }
        let e = Pizza::new(&EnvSpec::parse("pizza:grid=3,pizzas=8").unwrap())
            .err()
            .unwrap();
        assert!(
            matches!(&e, SpecError::BadValue { key, value, .. } if key == "pizzas" && value == "8"),
            "{e}"
        );
        assert!(e.to_string().contains("at most 7"), "{e}");
        assert!(Pizza::new(&EnvSpec::parse("pizza:grid=3,pizzas=7").unwrap()).is_ok());
        assert_eq!(PIZZA.sprites.len(), PIZZA.type_names.len());
    }
}
