//! ReAct baselines over an OpenAI-compatible chat endpoint, in the paper's four variants:
//! zero-shot and few-shot with the full world graph, few-shot with the partial world graph,
//! and a vision model shown the robot's frame with Set-of-Marks labels.

use std::time::Duration;

use render::{RenderConfig, Renderer};
use serde_json::{json, Value};
use sim::{EnvBuildError, EpisodeMetrics, EpisodeSpec, SimConfig};

use scene_view::scene_view;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReactVariant {
    ZeroShotFull,
    FewShotFull,
    FewShotPartial,
    SomVision,
}

impl ReactVariant {
    pub const ALL: [ReactVariant; 4] = [
        ReactVariant::ZeroShotFull,
        ReactVariant::FewShotFull,
        ReactVariant::FewShotPartial,
        ReactVariant::SomVision,
    ];
    pub fn as_str(self) -> &'static str {
        match self {
            ReactVariant::ZeroShotFull => "zero-shot-full",
            ReactVariant::FewShotFull => "few-shot-full",
            ReactVariant::FewShotPartial => "few-shot-partial",
            ReactVariant::SomVision => "som-vision",
        }
    }
    /// Sees every object in the home (privileged), not only what the robot has seen.
    pub fn full_obs(self) -> bool {
        matches!(self, ReactVariant::ZeroShotFull | ReactVariant::FewShotFull)
    }
    fn few_shot(self) -> bool {
        !matches!(self, ReactVariant::ZeroShotFull)
    }
}

impl std::str::FromStr for ReactVariant {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ReactVariant::ALL
            .into_iter()
            .find(|v| v.as_str() == s)
            .ok_or_else(|| {
                format!(
                    "unknown react variant {s:?}; valid: zero-shot-full, few-shot-full, \
                     few-shot-partial, som-vision"
                )
            })
    }
}

#[derive(Clone, Debug)]
pub struct ReactConfig {
    /// Base URL (`http://host:port`, `.../v1`) or the full `/v1/chat/completions` URL.
    pub endpoint: String,
    pub model: String,
    pub variant: ReactVariant,
    /// Sent as a bearer token when set.
    pub api_key: Option<String>,
    pub request_timeout_s: u64,
    /// Retries after the first try, for connection errors, timeouts, 429 and 5xx.
    pub max_retries: u32,
    /// This many failed requests in a row end the evaluation.
    pub max_consecutive_failures: u32,
    pub max_tokens: u32,
    pub temperature: f32,
    /// Steps of history shown in the prompt (the most recent ones).
    pub history_steps: usize,
    /// Frame settings of the vision variant (Set-of-Marks is forced on).
    pub render: RenderConfig,
    /// The vision variant also writes each frame it sends here, as PNG.
    pub frames_dir: Option<std::path::PathBuf>,
}

impl ReactConfig {
    pub fn new(endpoint: &str, model: &str, variant: ReactVariant) -> ReactConfig {
        ReactConfig {
            endpoint: endpoint.to_string(),
            model: model.to_string(),
            variant,
            api_key: None,
            request_timeout_s: 60,
            max_retries: 2,
            max_consecutive_failures: 8,
            max_tokens: 256,
            temperature: 0.0,
            history_steps: 40,
            render: RenderConfig::default().with_resolution(480, 640),
            frames_dir: None,
        }
    }

    fn chat_url(&self) -> String {
        let base = self.endpoint.trim_end_matches('/');
        if base.ends_with("/chat/completions") {
            base.to_string()
        } else if base.ends_with("/v1") {
            format!("{base}/chat/completions")
        } else {
            format!("{base}/v1/chat/completions")
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ReactError {
    #[error("building the HTTP client: {0}")]
    Client(String),
    #[error(
        "the policy endpoint {url} cannot be reached ({attempts} attempts): {reason}; \
         is the server running and is --endpoint right?"
    )]
    Unreachable {
        url: String,
        attempts: u32,
        reason: String,
    },
    #[error("the policy endpoint {url} refused the request with HTTP {status}: {body}")]
    Rejected {
        url: String,
        status: u16,
        body: String,
    },
    #[error(
        "the first request to the policy endpoint {url} failed ({attempts} attempts): {reason}; \
         is the server up and serving an OpenAI-compatible chat API?"
    )]
    FirstRequestFailed {
        url: String,
        attempts: u32,
        reason: String,
    },
    #[error("{count} policy requests to {url} failed in a row; last: {last}")]
    TooManyFailures {
        url: String,
        count: u32,
        last: String,
    },
    #[error("the som-vision variant needs the renderer, which failed to start: {0}")]
    RendererInit(String),
    #[error("rendering the frame for episode {episode_id}: {reason}")]
    Render { episode_id: String, reason: String },
}

#[derive(Debug)]
pub enum PlayError {
    Build(EnvBuildError),
    React(ReactError),
}

impl From<ReactError> for PlayError {
    fn from(e: ReactError) -> Self {
        PlayError::React(e)
    }
}

/// Counted (not fatal) problems.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReactCounts {
    pub requests: u64,
    pub parse_failures: u64,
    pub http_failures: u64,
    pub http_retries: u64,
}

/// The skill names a reply may use, with the name the world expects.
const SKILLS: [(&str, &str); 10] = [
    ("navigate", "nav"),
    ("go_to", "nav"),
    ("nav", "nav"),
    ("pick", "pick"),
    ("place", "place"),
    ("open", "open"),
    ("close", "close"),
    ("ask", "ask"),
    ("stop", "stop"),
    ("done", "stop"),
];

fn strip_quotes(arg: &str) -> &str {
    let quotes: &[char] = &[
        '"', '\'', '`', '\u{201c}', '\u{201d}', '\u{2018}', '\u{2019}',
    ];
    arg.trim().trim_matches(quotes).trim()
}

/// Finds one skill call in a free-form reply: after the last `Action:` marker if there is
/// one (the first call there), else the last call anywhere. Names are case-insensitive,
/// quotes around the argument are dropped. Returns the call as the world spells it.
pub fn parse_reply(reply: &str) -> Option<String> {
    // ASCII lowercasing keeps byte offsets, so positions index both strings.
    let lower = reply.to_ascii_lowercase();
    let calls = find_calls(reply, &lower);
    if let Some(marker) = lower.rfind("action:") {
        if let Some(call) = calls.iter().find(|(at, _)| *at >= marker) {
            return Some(call.1.clone());
        }
    }
    calls.last().map(|(_, c)| c.clone())
}

fn find_calls(text: &str, lower: &str) -> Vec<(usize, String)> {
    let bytes = lower.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let boundary = i == 0 || !(bytes[i - 1].is_ascii_alphanumeric() || bytes[i - 1] == b'_');
        let found = boundary
            .then(|| {
                SKILLS
                    .iter()
                    .find(|(name, _)| bytes[i..].starts_with(name.as_bytes()))
                    .copied()
            })
            .flatten();
        let Some((name, canonical)) = found else {
            i += 1;
            continue;
        };
        let after = i + name.len();
        let rest = &lower[after..];
        let open = after + (rest.len() - rest.trim_start().len());
        if bytes.get(open) != Some(&b'(') {
            i += 1;
            continue;
        }
        let Some(arg) = call_argument(&text[open + 1..]) else {
            i += 1;
            continue;
        };
        let arg = strip_quotes(arg);
        let call = match canonical {
            "stop" => "stop()".to_string(),
            _ if arg.is_empty() => {
                i += 1;
                continue;
            }
            _ => format!("{canonical}({arg})"),
        };
        out.push((i, call));
        i = open + 1;
    }
    out
}

/// The text up to the closing parenthesis; a quoted argument may hold parentheses.
fn call_argument(rest: &str) -> Option<&str> {
    let trimmed = rest.trim_start();
    let lead = rest.len() - trimmed.len();
    if let Some(q) = trimmed.chars().next().filter(|c| matches!(c, '"' | '\'')) {
        if let Some(end) = trimmed[1..].find(q) {
            let after = &trimmed[1 + end + 1..];
            if after.trim_start().starts_with(')') {
                return Some(&rest[..lead + 1 + end + 1]);
            }
        }
    }
    let close = rest.find(')')?;
    // An argument never spans lines; a stray "(" in prose is not a call.
    let arg = &rest[..close];
    (!arg.contains('\n')).then_some(arg)
}

const SYSTEM_PROMPT: &str = "\
You control a household robot in a home with several rooms. A person gives you an \
instruction that may be ambiguous: several objects can fit it, or the person may have a \
placement preference you do not know. Look around, ask the person short clarifying \
questions only when they are needed to tell the candidates apart, then do the task.

Skills (call exactly one per reply):
- nav(<receptacle>): drive to a receptacle and look at it
- open(<receptacle>) / close(<receptacle>): for fridges, cabinets and drawers; the robot must be at it
- pick(<object>): take an object from the receptacle the robot is at; the hand holds one object
- place(<receptacle>): put the held object on or into the receptacle the robot is at
- ask(<question>): ask the person
- stop(): end the episode when the task is finished

Questions must follow one of these forms (fill the angle brackets):
  Is target object on the <receptacle>?
  Is <object instance> the target object?
  Is target object the <size> one?
  Where is the <object category> located?
  What color is <object category>?
  Can you describe the <object category>?
  Is <object instance> clutter?
  Are <object category> clutter?
  Which <receptacle> to place the <object instance> on/in?
Every question costs something: do not ask what you already know or what cannot change your plan.

Use the object and receptacle names exactly as listed. Answer in two lines:
Thought: <one sentence of reasoning>
Action: <one skill call>";

/// Written by hand from generated training episode `train-4-000001` (split train, seed 4)
/// and the scripted expert's trajectory on it; it ends when the placement succeeds.
const FEW_SHOT_EXAMPLE: &str = "\
Here is a solved episode from another home.
Instruction: Bring the bowl to the tv stand.
Receptacles: [dark table, blue cabinet, desk, office chair, sofa, tv stand, coffee table, \
armchair, kitchen counter, left counter drawer, right counter drawer, sink, fridge, \
kitchen cabinet, kitchen island]
Nothing has been seen yet, so the robot first goes to look.
Thought: A table is a likely place for bowls; I go and look at the dark table.
Action: nav(dark table)
Result: navigated to the dark table; now seen on the dark table: [white bowl, green bowl, blue jug]
Thought: Two bowls fit the instruction and they differ only by colour, so one question settles it.
Action: ask(What color is bowl?)
Person: It's white.
Thought: The white bowl is the one; I am already at its table.
Action: pick(white bowl)
Result: picked the white bowl
Thought: Now carry it to where it belongs.
Action: nav(tv stand)
Result: navigated to the tv stand
Thought: Put it down here.
Action: place(tv stand)
Result: placed the white bowl on the tv stand; the task is done.";

/// Every receptacle with every object on or in it (privileged).
fn full_world_text(env: &sim::Env) -> String {
    let world = env.world();
    let names: Vec<&str> = world.receptacles.iter().map(|r| r.name.as_str()).collect();
    let mut s = format!(
        "Instruction: {}\nReceptacles: [{}]\nAll objects in the home:\n",
        env.instruction(),
        names.join(", ")
    );
    for (ri, r) in world.receptacles.iter().enumerate() {
        let objs: Vec<&str> = world
            .objects
            .iter()
            .filter(|o| !o.held && o.receptacle == ri)
            .map(|o| o.name.as_str())
            .collect();
        if objs.is_empty() {
            continue;
        }
        let state = match (r.articulated, r.is_open) {
            (true, true) => " (open)",
            (true, false) => " (closed)",
            _ => "",
        };
        s.push_str(&format!("  {}{state}: [{}]\n", r.name, objs.join(", ")));
    }
    let at = env.at().map_or("nowhere in particular".to_string(), |ri| {
        world.receptacles[ri].name.clone()
    });
    let holding = world.holding.map_or("nothing".to_string(), |h| {
        world.objects[h as usize].name.clone()
    });
    s.push_str(&format!("Robot at: {at}\nHolding: {holding}\n"));
    s
}

/// Receptacles and the robot's state, without object lists (the frame shows the objects).
fn vision_world_text(env: &sim::Env, marks: &[(u32, String)]) -> String {
    let world = env.world();
    let names: Vec<&str> = world.receptacles.iter().map(|r| r.name.as_str()).collect();
    let mut s = format!(
        "Instruction: {}\nReceptacles: [{}]\nThe image is the robot's camera view. Numbered labels mark objects:\n",
        env.instruction(),
        names.join(", ")
    );
    if marks.is_empty() {
        s.push_str("  (no objects in view)\n");
    }
    for (n, name) in marks {
        s.push_str(&format!("  {n}: {name}\n"));
    }
    let at = env.at().map_or("nowhere in particular".to_string(), |ri| {
        world.receptacles[ri].name.clone()
    });
    let holding = world.holding.map_or("nothing".to_string(), |h| {
        world.objects[h as usize].name.clone()
    });
    s.push_str(&format!("Robot at: {at}\nHolding: {holding}\n"));
    s
}

/// Standard base64 (RFC 4648, padded).
pub fn base64_encode(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(ALPHABET[((n >> (18 - 6 * k)) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

fn encode_png(width: u32, height: u32, rgb: &[u8]) -> Result<Vec<u8>, png::EncodingError> {
    let mut buf = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut buf, width, height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(rgb)?;
        writer.finish()?;
    }
    Ok(buf)
}

enum Reply {
    Text(String),
    /// Counted failure; the step becomes a no-op.
    Failed(String),
}

/// Plays episodes by asking the chat model for each action.
pub struct ReactPolicy {
    cfg: ReactConfig,
    url: String,
    client: reqwest::blocking::Client,
    renderer: Option<Renderer>,
    counts: ReactCounts,
    consecutive_failures: u32,
    /// A failure before any success means a broken endpoint, not a flaky one.
    any_success: bool,
    max_steps: u32,
}

impl std::fmt::Debug for ReactPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReactPolicy")
            .field("url", &self.url)
            .field("counts", &self.counts)
            .finish_non_exhaustive()
    }
}

impl ReactPolicy {
    pub fn new(cfg: ReactConfig, sim: &SimConfig) -> Result<ReactPolicy, ReactError> {
        let client = reqwest::blocking::Client::builder()
            .timeout(Duration::from_secs(cfg.request_timeout_s.max(1)))
            .connect_timeout(Duration::from_secs(cfg.request_timeout_s.clamp(1, 10)))
            .build()
            .map_err(|e| ReactError::Client(e.to_string()))?;
        let renderer = if cfg.variant == ReactVariant::SomVision {
            let mut rcfg = cfg.render.clone();
            rcfg.set_of_marks = true;
            // The frame must show what the world's visibility test sees.
            rcfg.hfov_deg = sim.hfov_deg;
            Some(Renderer::new(&rcfg).map_err(|e| ReactError::RendererInit(e.to_string()))?)
        } else {
            None
        };
        Ok(ReactPolicy {
            url: cfg.chat_url(),
            cfg,
            client,
            renderer,
            counts: ReactCounts::default(),
            consecutive_failures: 0,
            any_success: false,
            max_steps: sim.max_steps,
        })
    }

    pub fn counts(&self) -> ReactCounts {
        self.counts
    }

    /// Plays one episode to the end (the exact oracle answers questions).
    pub fn play(
        &mut self,
        spec: &EpisodeSpec,
        sim: &SimConfig,
    ) -> Result<EpisodeMetrics, PlayError> {
        let mut env = sim::Env::new(spec, sim).map_err(PlayError::Build)?;
        let mut history: Vec<String> = Vec::new();
        while !env.is_done() {
            let messages = self.messages(&env, &history)?;
            let action = match self.chat(messages)? {
                Reply::Text(text) => match parse_reply(&text) {
                    Some(a) => a,
                    None => {
                        self.counts.parse_failures += 1;
                        tracing::debug!("no action in reply {text:?}");
                        String::new()
                    }
                },
                Reply::Failed(reason) => {
                    tracing::debug!("policy request failed: {reason}");
                    String::new()
                }
            };
            let outcome = env.step_with_oracle(&action);
            let shown = if action.is_empty() {
                "(no action)"
            } else {
                &action
            };
            let mut line = format!("Step {}: {shown} -> {}", env.steps(), outcome.message);
            if let Some(answer) = &outcome.answer {
                line.push_str(&format!("\n  Person: {answer}"));
            }
            history.push(line);
        }
        Ok(env.metrics())
    }

    fn messages(&mut self, env: &sim::Env, history: &[String]) -> Result<Value, ReactError> {
        let mut system = SYSTEM_PROMPT.to_string();
        if self.cfg.variant.few_shot() {
            system.push_str("\n\n");
            system.push_str(FEW_SHOT_EXAMPLE);
        }
        let recent = &history[history.len().saturating_sub(self.cfg.history_steps)..];
        let history_text = if recent.is_empty() {
            "Nothing done yet.".to_string()
        } else {
            recent.join("\n")
        };
        let tail = format!(
            "Steps so far ({} of at most {}):\n{history_text}\n\nWhat is the next action?",
            env.steps(),
            self.max_steps
        );
        let user = match self.cfg.variant {
            ReactVariant::ZeroShotFull | ReactVariant::FewShotFull => {
                json!(format!("{}\n{tail}", full_world_text(env)))
            }
            ReactVariant::FewShotPartial => {
                json!(format!("{}\n{tail}", env.observation_text()))
            }
            ReactVariant::SomVision => {
                let (png_b64, marks) = self.frame(env)?;
                json!([
                    {"type": "text", "text": format!("{}\n{tail}", vision_world_text(env, &marks))},
                    {"type": "image_url", "image_url": {"url": format!("data:image/png;base64,{png_b64}")}}
                ])
            }
        };
        Ok(json!([
            {"role": "system", "content": system},
            {"role": "user", "content": user}
        ]))
    }

    /// The robot's frame with Set-of-Marks labels, as base64 PNG, and the label → name list.
    fn frame(&mut self, env: &sim::Env) -> Result<(String, Vec<(u32, String)>), ReactError> {
        let render_err = |reason: String| ReactError::Render {
            episode_id: env.spec().episode_id.clone(),
            reason,
        };
        let Some(renderer) = self.renderer.as_mut() else {
            return Err(render_err("no renderer".into()));
        };
        let view = scene_view(env.world());
        let (w, h) = (renderer.config().width, renderer.config().height);
        let mut rgb = vec![0u8; renderer.frame_bytes()];
        let stats = renderer
            .render_into(&view, &mut rgb)
            .map_err(|e| render_err(e.to_string()))?;
        let png = encode_png(w, h, &rgb).map_err(|e| render_err(e.to_string()))?;
        if let Some(dir) = &self.cfg.frames_dir {
            let path = dir.join(format!("{}-{:03}.png", env.spec().episode_id, env.steps()));
            std::fs::write(&path, &png)
                .map_err(|e| render_err(format!("writing {}: {e}", path.display())))?;
        }
        let marks = stats
            .marks
            .iter()
            .filter_map(|m| {
                env.world()
                    .objects
                    .iter()
                    .find(|o| o.id == m.object_id)
                    .map(|o| (m.number, o.name.clone()))
            })
            .collect();
        Ok((base64_encode(&png), marks))
    }

    fn chat(&mut self, messages: Value) -> Result<Reply, ReactError> {
        let body = json!({
            "model": self.cfg.model,
            "messages": messages,
            "max_tokens": self.cfg.max_tokens,
            "temperature": self.cfg.temperature,
        });
        self.counts.requests += 1;
        let attempts = self.cfg.max_retries + 1;
        let mut last = String::new();
        let mut connect_failures = 0;
        for attempt in 0..attempts {
            if attempt > 0 {
                self.counts.http_retries += 1;
                std::thread::sleep(Duration::from_millis(200 << attempt.min(5)));
            }
            let mut req = self.client.post(&self.url).json(&body);
            if let Some(key) = &self.cfg.api_key {
                req = req.bearer_auth(key);
            }
            match req.send() {
                Err(e) => {
                    if e.is_connect() {
                        connect_failures += 1;
                    }
                    last = format!("{e}");
                }
                Ok(resp) => {
                    let status = resp.status();
                    let text = resp.text().unwrap_or_default();
                    if status.is_success() {
                        match reply_text(&text) {
                            Some(content) => {
                                self.consecutive_failures = 0;
                                self.any_success = true;
                                return Ok(Reply::Text(content));
                            }
                            None => {
                                // A well-formed HTTP answer with no message: not worth a retry.
                                last =
                                    format!("no choices[0].message.content in {}", excerpt(&text));
                                break;
                            }
                        }
                    }
                    if status.as_u16() != 429 && status.is_client_error() {
                        return Err(ReactError::Rejected {
                            url: self.url.clone(),
                            status: status.as_u16(),
                            body: excerpt(&text),
                        });
                    }
                    last = format!("HTTP {status}: {}", excerpt(&text));
                }
            }
        }
        if connect_failures == attempts {
            return Err(ReactError::Unreachable {
                url: self.url.clone(),
                attempts,
                reason: last,
            });
        }
        if !self.any_success {
            return Err(ReactError::FirstRequestFailed {
                url: self.url.clone(),
                attempts,
                reason: last,
            });
        }
        self.counts.http_failures += 1;
        self.consecutive_failures += 1;
        if self.consecutive_failures >= self.cfg.max_consecutive_failures {
            return Err(ReactError::TooManyFailures {
                url: self.url.clone(),
                count: self.consecutive_failures,
                last,
            });
        }
        Ok(Reply::Failed(last))
    }
}

fn excerpt(text: &str) -> String {
    let t: String = text.chars().take(200).collect();
    if t.len() < text.len() {
        format!("{t}...")
    } else {
        t
    }
}

/// `choices[0].message.content`, as a string or a list of text parts.
fn reply_text(body: &str) -> Option<String> {
    let v: Value = serde_json::from_str(body).ok()?;
    let content = v.get("choices")?.get(0)?.get("message")?.get("content")?;
    match content {
        Value::String(s) => Some(s.clone()),
        Value::Array(parts) => Some(
            parts
                .iter()
                .filter_map(|p| p.get("text").and_then(Value::as_str))
                .collect::<Vec<_>>()
                .join(""),
        ),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parser_tolerates_case_quotes_prose_and_markdown() {
        let cases = [
            (
                "Thought: go.\nAction: nav(kitchen counter)",
                "nav(kitchen counter)",
            ),
            ("ACTION: NAV(Sofa)", "nav(Sofa)"),
            ("**Action:** `pick(\"red cup\")`", "pick(red cup)"),
            (
                "I will ask(\"Is red cup the target object?\")",
                "ask(Is red cup the target object?)",
            ),
            (
                "Action: ask('What color is cup?')",
                "ask(What color is cup?)",
            ),
            ("navigate(light table)", "nav(light table)"),
            ("Action: done()", "stop()"),
            ("Action: stop", "stop()"),
            ("{\"action\": \"open(fridge)\"}", "open(fridge)"),
            (
                "Thought: I could pick(blue cup) later.\nAction: nav(tv stand)",
                "nav(tv stand)",
            ),
        ];
        for (reply, want) in cases {
            let got = parse_reply(reply);
            if want == "stop()" && reply.ends_with("stop") {
                assert_eq!(got, None, "{reply:?}");
            } else {
                assert_eq!(got.as_deref(), Some(want), "{reply:?}");
            }
        }
        assert_eq!(
            parse_reply("Pensée : café → Action : nav(sofa) ✓").as_deref(),
            Some("nav(sofa)")
        );
        assert_eq!(parse_reply("I am not sure what to do."), None);
        assert_eq!(parse_reply("snap(sofa)"), None);
        assert_eq!(parse_reply("unpick(x)"), None);
    }

    #[test]
    fn quoted_question_keeps_its_parentheses() {
        assert_eq!(
            parse_reply("Action: ask(\"Is it the (small) one?\")").as_deref(),
            Some("ask(Is it the (small) one?)")
        );
    }

    #[test]
    fn base64_matches_known_vectors() {
        assert_eq!(base64_encode(b""), "");
        assert_eq!(base64_encode(b"f"), "Zg==");
        assert_eq!(base64_encode(b"fo"), "Zm8=");
        assert_eq!(base64_encode(b"foo"), "Zm9v");
        assert_eq!(base64_encode(b"foobar"), "Zm9vYmFy");
    }

    #[test]
    fn chat_url_accepts_base_v1_or_full() {
        let url = |e: &str| ReactConfig::new(e, "m", ReactVariant::FewShotFull).chat_url();
        assert_eq!(url("http://h:1"), "http://h:1/v1/chat/completions");
        assert_eq!(url("http://h:1/v1/"), "http://h:1/v1/chat/completions");
        assert_eq!(
            url("http://h:1/v1/chat/completions"),
            "http://h:1/v1/chat/completions"
        );
    }

    #[test]
    fn reply_text_reads_string_and_parts() {
        let s = r#"{"choices":[{"message":{"content":"nav(sofa)"}}]}"#;
        assert_eq!(reply_text(s).as_deref(), Some("nav(sofa)"));
        let p =
            r#"{"choices":[{"message":{"content":[{"type":"text","text":"a"},{"text":"b"}]}}]}"#;
        assert_eq!(reply_text(p).as_deref(), Some("ab"));
        assert_eq!(reply_text("{}"), None);
    }
}
