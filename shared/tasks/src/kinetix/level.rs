//! Kinetix level files (the JSON that Kinetix's editor exports): parsed into plain structs.
//!
//! Two layouts exist among the shipped levels: five carry `"version": "1.0.0"` and write whole
//! numbers as JSON integers, five have no version and write floats. Both are read here: every
//! number may be an integer or a float, every flag a bool or 0/1, every 2-vector `{"0": x,
//! "1": y}` or `[x, y]`. A missing or ill-typed field is refused with one line naming the file
//! and the field's path, e.g. `level car_launch.json: env_state.polygon[3].density: missing`.

use anyhow::{Result, anyhow, bail};
use serde_json::Value;

/// Slots of the "large" Kinetix layout.
pub const NUM_POLYGONS: usize = 12;
pub const NUM_CIRCLES: usize = 4;
pub const NUM_SHAPES: usize = NUM_POLYGONS + NUM_CIRCLES;
pub const NUM_JOINTS: usize = 6;
pub const NUM_THRUSTERS: usize = 2;
pub const MAX_POLYGON_VERTICES: usize = 4;
pub const NUM_MOTOR_BINDINGS: usize = 4;
pub const NUM_THRUSTER_BINDINGS: usize = 2;
/// Polygons 1..4 are the fixed left wall, right wall and ceiling (not observed).
pub const NUM_STATIC_FIXATED_POLYS: usize = 4;

/// Shape roles (`role` field): colours in Kinetix's renderer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Grey: plain matter.
    Default = 0,
    /// Green: must reach a blue shape.
    Green = 1,
    /// Blue: the goal.
    Blue = 2,
    /// Red: touching it with green fails the episode.
    Red = 3,
}

impl Role {
    fn from_index(i: i64) -> Option<Self> {
        Some(match i {
            0 => Self::Default,
            1 => Self::Green,
            2 => Self::Blue,
            3 => Self::Red,
            _ => return None,
        })
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum Geometry {
    /// Vertices relative to the shape's position, in its body frame (3 or 4 of them).
    Polygon(Vec<[f32; 2]>),
    Circle {
        radius: f32,
    },
}

/// One rigid body (Kinetix gives each shape its own body; fixed joints glue them).
#[derive(Debug, Clone, PartialEq)]
pub struct Shape {
    pub active: bool,
    pub geometry: Geometry,
    pub position: [f32; 2],
    pub rotation: f32,
    pub velocity: [f32; 2],
    pub angular_velocity: f32,
    /// 0 for static (fixated) shapes.
    pub inverse_mass: f32,
    pub inverse_inertia: f32,
    pub density: f32,
    pub friction: f32,
    pub restitution: f32,
    pub role: Role,
    /// 0: collides with mode 2 only; 1: normal; 2: collides with everything.
    pub collision_mode: u8,
}

impl Shape {
    pub fn is_static(&self) -> bool {
        self.inverse_mass == 0.0
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub active: bool,
    /// Shape indices in the combined list (polygons 0..12, then circles 12..16).
    pub a: usize,
    pub b: usize,
    /// Anchor in a's and b's body frames.
    pub a_relative_pos: [f32; 2],
    pub b_relative_pos: [f32; 2],
    pub is_fixed: bool,
    /// Reference relative rotation (b minus a) of the joint.
    pub rotation: f32,
    pub motor_on: bool,
    pub motor_speed: f32,
    pub motor_power: f32,
    pub motor_binding: usize,
    pub has_limits: bool,
    pub min_rotation: f32,
    pub max_rotation: f32,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Thruster {
    pub active: bool,
    /// Shape index in the combined list.
    pub object: usize,
    /// Position in the body frame of `object`.
    pub relative_position: [f32; 2],
    /// Direction of the push in the body frame.
    pub rotation: f32,
    pub power: f32,
    pub binding: usize,
}

/// A parsed level.
#[derive(Debug, Clone, PartialEq)]
pub struct Level {
    pub name: String,
    /// `NUM_POLYGONS` polygons then `NUM_CIRCLES` circles.
    pub shapes: Vec<Shape>,
    pub joints: Vec<Joint>,
    pub thrusters: Vec<Thruster>,
    /// Which shape pairs may collide (false for shapes joined, directly or through others).
    pub collision_matrix: Vec<Vec<bool>>,
}

/// A JSON node with the path that led to it, for error messages.
#[derive(Clone)]
struct Node<'a> {
    value: &'a Value,
    path: String,
}

struct Parser<'a> {
    file: &'a str,
}

impl<'a> Parser<'a> {
    fn err(&self, path: &str, what: &str) -> anyhow::Error {
        anyhow!("level {}: {path}: {what}", self.file)
    }

    fn get<'v>(&self, node: &Node<'v>, key: &str) -> Result<Node<'v>> {
        let path = format!("{}.{key}", node.path);
        let value = node
            .value
            .get(key)
            .ok_or_else(|| self.err(&path, "missing"))?;
        Ok(Node { value, path })
    }

    fn number(&self, node: &Node<'_>, key: &str) -> Result<f32> {
        self.as_number(&self.get(node, key)?)
    }

    fn as_number(&self, n: &Node<'_>) -> Result<f32> {
        let x = n
            .value
            .as_f64()
            .ok_or_else(|| self.err(&n.path, &format!("expected a number, found {}", n.value)))?;
        if !x.is_finite() {
            return Err(self.err(&n.path, "not finite"));
        }
        Ok(x as f32)
    }

    fn index(&self, node: &Node<'_>, key: &str, below: usize) -> Result<usize> {
        let n = self.get(node, key)?;
        let path = n.path.clone();
        let x = self.as_number(&n)?;
        if x < 0.0 || x.fract() != 0.0 || x as usize >= below {
            return Err(self.err(
                &path,
                &format!("expected an integer in 0..{below}, found {x}"),
            ));
        }
        Ok(x as usize)
    }

    fn flag(&self, node: &Node<'_>, key: &str) -> Result<bool> {
        let n = self.get(node, key)?;
        let path = n.path.clone();
        match n.value {
            Value::Bool(b) => Ok(*b),
            Value::Number(x) if x.as_f64() == Some(0.0) => Ok(false),
            Value::Number(x) if x.as_f64() == Some(1.0) => Ok(true),
            other => Err(self.err(&path, &format!("expected a bool, found {other}"))),
        }
    }

    /// A 2-vector written `{"0": x, "1": y}` or `[x, y]`.
    fn vec2(&self, node: &Node<'_>, key: &str) -> Result<[f32; 2]> {
        self.as_vec2(&self.get(node, key)?)
    }

    fn as_vec2(&self, n: &Node<'_>) -> Result<[f32; 2]> {
        let mut out = [0.0; 2];
        for (i, slot) in out.iter_mut().enumerate() {
            let item = match n.value {
                Value::Array(a) => a.get(i),
                Value::Object(o) => o.get(&i.to_string()),
                _ => None,
            };
            let path = format!("{}[{i}]", n.path);
            let item = item.ok_or_else(|| self.err(&path, "missing (expected a 2-vector)"))?;
            *slot = self.as_number(&Node { value: item, path })?;
        }
        Ok(out)
    }

    /// The `i`-th element of a list written as a JSON array or an object keyed "0", "1", ...
    fn item<'v>(&self, list: &Node<'v>, i: usize) -> Option<&'v Value> {
        match list.value {
            Value::Array(a) => a.get(i),
            Value::Object(o) => o.get(&i.to_string()),
            _ => None,
        }
    }

    /// The list `key` of `node`, which must hold at least `len` entries.
    fn list<'v>(&self, node: &Node<'v>, key: &str, len: usize) -> Result<Vec<(String, &'v Value)>> {
        let n = self.get(node, key)?;
        let path = n.path.clone();
        (0..len)
            .map(|i| {
                let p = format!("{path}[{i}]");
                let v = self
                    .item(&n, i)
                    .ok_or_else(|| self.err(&p, &format!("missing (the layout has {len})")))?;
                Ok((p, v))
            })
            .collect()
    }

    fn shape(&self, path: &str, value: &Value, circle: bool) -> Result<Shape> {
        let node = &Node {
            value,
            path: path.to_string(),
        };
        let active = self.flag(node, "active")?;
        let geometry = if circle {
            Geometry::Circle {
                radius: self.number(node, "radius")?,
            }
        } else {
            let n = self.index(node, "n_vertices", MAX_POLYGON_VERTICES + 1)?;
            let vertices = self.get(node, "vertices")?;
            let vpath = vertices.path.clone();
            let vs = (0..n)
                .map(|i| {
                    let p = format!("{vpath}[{i}]");
                    let v = self
                        .item(&vertices, i)
                        .ok_or_else(|| self.err(&p, "missing"))?;
                    self.as_vec2(&Node { value: v, path: p })
                })
                .collect::<Result<Vec<_>>>()?;
            if active && n < 3 {
                bail!(self.err(
                    &format!("{path}.n_vertices"),
                    "an active polygon needs >= 3"
                ));
            }
            Geometry::Polygon(vs)
        };
        let role_raw = self.number(node, "role")?;
        let role = Role::from_index(role_raw as i64)
            .filter(|_| role_raw.fract() == 0.0)
            .ok_or_else(|| {
                self.err(
                    &format!("{path}.role"),
                    &format!("expected 0..3, found {role_raw}"),
                )
            })?;
        let mode = self.index(node, "collision_mode", 3)? as u8;
        let shape = Shape {
            active,
            geometry,
            position: self.vec2(node, "position")?,
            rotation: self.number(node, "rotation")?,
            velocity: self.vec2(node, "velocity")?,
            angular_velocity: self.number(node, "angular_velocity")?,
            inverse_mass: self.number(node, "inverse_mass")?,
            inverse_inertia: self.number(node, "inverse_inertia")?,
            density: self.number(node, "density")?,
            friction: self.number(node, "friction")?,
            restitution: self.number(node, "restitution")?,
            role,
            collision_mode: mode,
        };
        if shape.active && (shape.inverse_mass < 0.0 || shape.inverse_inertia < 0.0) {
            bail!(self.err(&format!("{path}.inverse_mass"), "negative"));
        }
        Ok(shape)
    }

    fn joint(&self, path: &str, value: &Value) -> Result<Joint> {
        let node = &Node {
            value,
            path: path.to_string(),
        };
        Ok(Joint {
            active: self.flag(node, "active")?,
            a: self.index(node, "a_index", NUM_SHAPES)?,
            b: self.index(node, "b_index", NUM_SHAPES)?,
            a_relative_pos: self.vec2(node, "a_relative_pos")?,
            b_relative_pos: self.vec2(node, "b_relative_pos")?,
            is_fixed: self.flag(node, "is_fixed_joint")?,
            rotation: self.number(node, "rotation")?,
            motor_on: self.flag(node, "motor_on")?,
            motor_speed: self.number(node, "motor_speed")?,
            motor_power: self.number(node, "motor_power")?,
            motor_binding: self.index(node, "motor_binding", NUM_MOTOR_BINDINGS)?,
            has_limits: self.flag(node, "motor_has_joint_limits")?,
            min_rotation: self.number(node, "min_rotation")?,
            max_rotation: self.number(node, "max_rotation")?,
        })
    }

    fn thruster(&self, path: &str, value: &Value) -> Result<Thruster> {
        let node = &Node {
            value,
            path: path.to_string(),
        };
        Ok(Thruster {
            active: self.flag(node, "active")?,
            object: self.index(node, "object_index", NUM_SHAPES)?,
            relative_position: self.vec2(node, "relative_position")?,
            rotation: self.number(node, "rotation")?,
            power: self.number(node, "power")?,
            binding: self.index(node, "thruster_binding", NUM_THRUSTER_BINDINGS)?,
        })
    }
}

/// Parses level JSON; `file` names it in errors, `name` is the level's name.
pub fn parse_level(text: &str, file: &str, name: &str) -> Result<Level> {
    let root: Value =
        serde_json::from_str(text).map_err(|e| anyhow!("level {file}: not JSON: {e}"))?;
    let p = Parser { file };
    let top = Node {
        value: &root,
        path: String::new(),
    };
    let state = Node {
        value: p.get(&top, "env_state")?.value,
        path: "env_state".to_string(),
    };
    let polygons = p.list(&state, "polygon", NUM_POLYGONS)?;
    let circles = p.list(&state, "circle", NUM_CIRCLES)?;
    let mut shapes = Vec::with_capacity(NUM_SHAPES);
    for (path, v) in &polygons {
        shapes.push(p.shape(path, v, false)?);
    }
    for (path, v) in &circles {
        shapes.push(p.shape(path, v, true)?);
    }
    let joints = p
        .list(&state, "joint", NUM_JOINTS)?
        .iter()
        .map(|(path, v)| p.joint(path, v))
        .collect::<Result<Vec<_>>>()?;
    let thrusters = p
        .list(&state, "thruster", NUM_THRUSTERS)?
        .iter()
        .map(|(path, v)| p.thruster(path, v))
        .collect::<Result<Vec<_>>>()?;
    let rows = p.list(&state, "collision_matrix", NUM_SHAPES)?;
    let mut collision_matrix = vec![vec![false; NUM_SHAPES]; NUM_SHAPES];
    for (i, (path, row)) in rows.iter().enumerate() {
        let row = Node {
            value: row,
            path: path.clone(),
        };
        for (j, cell) in collision_matrix[i].iter_mut().enumerate() {
            let cp = format!("{path}[{j}]");
            let v = p.item(&row, j).ok_or_else(|| p.err(&cp, "missing"))?;
            *cell = match v {
                Value::Bool(b) => *b,
                Value::Number(x) => x.as_f64() != Some(0.0),
                other => bail!(p.err(&cp, &format!("expected a bool, found {other}"))),
            };
        }
    }
    for (i, j) in joints.iter().enumerate().filter(|(_, j)| j.active) {
        for (end, s) in [("a_index", j.a), ("b_index", j.b)] {
            if !shapes[s].active {
                bail!(p.err(
                    &format!("env_state.joint[{i}].{end}"),
                    &format!("joins inactive shape {s}")
                ));
            }
        }
    }
    for (i, t) in thrusters.iter().enumerate().filter(|(_, t)| t.active) {
        if !shapes[t.object].active {
            bail!(p.err(
                &format!("env_state.thruster[{i}].object_index"),
                &format!("on inactive shape {}", t.object)
            ));
        }
    }
    Ok(Level {
        name: name.to_string(),
        shapes,
        joints,
        thrusters,
        collision_matrix,
    })
}
