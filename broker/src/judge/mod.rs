//! Judge backends: the exact oracle, any OpenAI-compatible server pool, and `both` (the LLM
//! rewards, the oracle measures how often it agrees). Every call returns exactly one
//! [`JudgeOutcome`]: a verdict, or a declared fallback that is counted and logged.

pub mod cache;
pub mod openai;

use std::future::Future;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use sim::{JudgeContext, Verdict};

use crate::prompt::{PromptOptions, SamplingOptions, StructuredOutput};
pub use openai::{OpenAiConnectError, OpenAiJudge};

/// Which judge answers the agent's questions.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum JudgeMode {
    /// The exact oracle, in process.
    #[default]
    #[serde(rename = "oracle")]
    Oracle,
    /// An OpenAI-compatible server pool.
    #[serde(rename = "openai")]
    OpenAi,
    /// The server pool rewards; the oracle measures agreement.
    #[serde(rename = "both")]
    Both,
}

/// What answers a request whose LLM attempts all failed.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum FallbackPolicy {
    /// A fixed "cannot answer" verdict that is never useful (no reward from a failure).
    #[default]
    NotUseful,
    /// The exact oracle (only when the run's config says so).
    Oracle,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct CacheConfig {
    pub enabled: bool,
    pub max_entries: usize,
    /// Append verdicts to this JSONL file and load it at start; none = memory only.
    pub path: Option<PathBuf>,
}

impl Default for CacheConfig {
    fn default() -> Self {
        CacheConfig {
            enabled: true,
            max_entries: 1_000_000,
            path: None,
        }
    }
}

/// The OpenAI-compatible server pool (vLLM, llama.cpp server, SGLang, `askact judge-serve`).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct OpenAiConfig {
    /// Base URLs such as `http://127.0.0.1:8000` (a trailing `/v1` is optional).
    pub servers: Vec<String>,
    /// Model name; empty = the first model the first reachable server lists.
    pub model: String,
    /// Sent as a bearer token when not empty.
    pub api_key: String,
    pub structured_output: StructuredOutput,
    pub prompt: PromptOptions,
    pub sampling: SamplingOptions,
    /// Requests in flight per server (vLLM batches them continuously).
    pub concurrency_per_server: usize,
    pub request_timeout_ms: u64,
    pub connect_timeout_ms: u64,
    /// Attempts per request, each on the least-loaded server not yet tried.
    pub max_attempts: u32,
    pub backoff_initial_ms: u64,
    pub backoff_max_ms: u64,
    /// Consecutive failures after which a server leaves the pool until a probe succeeds.
    pub eject_after_failures: u32,
    pub probe_interval_ms: u64,
    pub fallback: FallbackPolicy,
    /// The answer of a [`FallbackPolicy::NotUseful`] fallback.
    pub fallback_answer: String,
    pub cache: CacheConfig,
}

impl Default for OpenAiConfig {
    fn default() -> Self {
        OpenAiConfig {
            servers: vec!["http://127.0.0.1:8000".to_string()],
            model: String::new(),
            api_key: String::new(),
            structured_output: StructuredOutput::default(),
            prompt: PromptOptions::default(),
            sampling: SamplingOptions::default(),
            concurrency_per_server: 8,
            request_timeout_ms: 30_000,
            connect_timeout_ms: 2_000,
            max_attempts: 4,
            backoff_initial_ms: 20,
            backoff_max_ms: 1_000,
            eject_after_failures: 3,
            probe_interval_ms: 500,
            fallback: FallbackPolicy::default(),
            fallback_answer: "Sorry, I can't answer that right now.".to_string(),
            cache: CacheConfig::default(),
        }
    }
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct JudgeConfig {
    pub mode: JudgeMode,
    pub openai: OpenAiConfig,
}

/// Where a verdict came from.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum VerdictSource {
    Oracle,
    Llm,
    Cache,
    /// Every attempt failed; see [`JudgeOutcome::fallback_reason`].
    Fallback,
}

/// The one answer to one judge request.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct JudgeOutcome {
    pub verdict: Verdict,
    pub source: VerdictSource,
    /// Why the fallback happened (the last attempt's error).
    pub fallback_reason: Option<String>,
    pub latency_us: u64,
    /// HTTP attempts made (0 for oracle and cache answers).
    pub attempts: u32,
    /// `both` mode: the oracle's verdict on the same question.
    pub oracle: Option<Verdict>,
}

impl JudgeOutcome {
    pub fn is_fallback(&self) -> bool {
        self.source == VerdictSource::Fallback
    }
}

/// Counters every backend updates; [`JudgeStats`] is their snapshot.
#[derive(Default, Debug)]
pub struct JudgeCounters {
    pub requests: AtomicU64,
    pub answered: AtomicU64,
    pub from_oracle: AtomicU64,
    pub from_llm: AtomicU64,
    pub cache_hits: AtomicU64,
    pub fallbacks: AtomicU64,
    pub fallbacks_to_oracle: AtomicU64,
    pub parse_failures: AtomicU64,
    pub http_errors: AtomicU64,
    pub timeouts: AtomicU64,
    pub connect_errors: AtomicU64,
    pub no_server_available: AtomicU64,
    pub attempts: AtomicU64,
    pub retries: AtomicU64,
    pub ejections: AtomicU64,
    pub readmissions: AtomicU64,
    pub compared: AtomicU64,
    pub agree_useful: AtomicU64,
    pub agree_answer: AtomicU64,
    pub latency_us_total: AtomicU64,
}

impl JudgeCounters {
    pub(crate) fn bump(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }

    pub fn snapshot(&self) -> JudgeStats {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        JudgeStats {
            requests: get(&self.requests),
            answered: get(&self.answered),
            from_oracle: get(&self.from_oracle),
            from_llm: get(&self.from_llm),
            cache_hits: get(&self.cache_hits),
            fallbacks: get(&self.fallbacks),
            fallbacks_to_oracle: get(&self.fallbacks_to_oracle),
            parse_failures: get(&self.parse_failures),
            http_errors: get(&self.http_errors),
            timeouts: get(&self.timeouts),
            connect_errors: get(&self.connect_errors),
            no_server_available: get(&self.no_server_available),
            attempts: get(&self.attempts),
            retries: get(&self.retries),
            ejections: get(&self.ejections),
            readmissions: get(&self.readmissions),
            compared: get(&self.compared),
            agree_useful: get(&self.agree_useful),
            agree_answer: get(&self.agree_answer),
            latency_us_total: get(&self.latency_us_total),
        }
    }

    /// Counts one finished request.
    pub(crate) fn record(&self, outcome: &JudgeOutcome) {
        Self::bump(&self.answered);
        self.latency_us_total
            .fetch_add(outcome.latency_us, Ordering::Relaxed);
        match outcome.source {
            VerdictSource::Oracle => Self::bump(&self.from_oracle),
            VerdictSource::Llm => Self::bump(&self.from_llm),
            VerdictSource::Cache => Self::bump(&self.cache_hits),
            VerdictSource::Fallback => Self::bump(&self.fallbacks),
        }
    }
}

/// A snapshot of a backend's counters.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq, Default)]
pub struct JudgeStats {
    pub requests: u64,
    pub answered: u64,
    pub from_oracle: u64,
    pub from_llm: u64,
    pub cache_hits: u64,
    pub fallbacks: u64,
    pub fallbacks_to_oracle: u64,
    /// Replies that were not valid JSON or lacked the verdict fields.
    pub parse_failures: u64,
    pub http_errors: u64,
    pub timeouts: u64,
    pub connect_errors: u64,
    pub no_server_available: u64,
    /// HTTP attempts sent to servers.
    pub attempts: u64,
    pub retries: u64,
    pub ejections: u64,
    pub readmissions: u64,
    /// `both` mode: LLM verdicts compared with the oracle, and how many agreed.
    pub compared: u64,
    pub agree_useful: u64,
    pub agree_answer: u64,
    pub latency_us_total: u64,
}

impl JudgeStats {
    /// `both` mode: the fraction of compared questions where the LLM's usefulness matched
    /// the oracle's (the reward term depends on usefulness only).
    pub fn usefulness_agreement(&self) -> Option<f64> {
        (self.compared > 0).then(|| self.agree_useful as f64 / self.compared as f64)
    }
}

pub type JudgeFuture<'a> = Pin<Box<dyn Future<Output = JudgeOutcome> + Send + 'a>>;

/// A judge: one outcome per question, never an error (failures become fallbacks).
pub trait JudgeBackend: Send + Sync {
    fn judge<'a>(&'a self, ctx: &'a JudgeContext) -> JudgeFuture<'a>;
    fn stats(&self) -> JudgeStats;
}

/// The exact oracle (`sim::oracle_judge`), answered inline: it takes microseconds.
#[derive(Default)]
pub struct OracleJudge {
    counters: JudgeCounters,
}

impl OracleJudge {
    pub fn new() -> OracleJudge {
        OracleJudge::default()
    }

    fn judge_now(&self, ctx: &JudgeContext) -> JudgeOutcome {
        let started = Instant::now();
        JudgeCounters::bump(&self.counters.requests);
        let verdict = sim::oracle_judge(ctx);
        let outcome = JudgeOutcome {
            verdict,
            source: VerdictSource::Oracle,
            fallback_reason: None,
            latency_us: elapsed_us(started),
            attempts: 0,
            oracle: None,
        };
        self.counters.record(&outcome);
        outcome
    }
}

impl JudgeBackend for OracleJudge {
    fn judge<'a>(&'a self, ctx: &'a JudgeContext) -> JudgeFuture<'a> {
        let outcome = self.judge_now(ctx);
        Box::pin(std::future::ready(outcome))
    }

    fn stats(&self) -> JudgeStats {
        self.counters.snapshot()
    }
}

/// The LLM pool gives the reward; the oracle is asked too, and agreement is counted.
pub struct BothJudge {
    llm: OpenAiJudge,
}

/// Answers compare case- and punctuation-insensitively ("Yes." == "yes").
pub fn same_answer(a: &str, b: &str) -> bool {
    let norm = |s: &str| {
        s.chars()
            .filter(|c| c.is_alphanumeric() || c.is_whitespace())
            .collect::<String>()
            .to_lowercase()
            .split_whitespace()
            .collect::<Vec<_>>()
            .join(" ")
    };
    norm(a) == norm(b)
}

impl BothJudge {
    pub fn new(llm: OpenAiJudge) -> BothJudge {
        BothJudge { llm }
    }
}

impl JudgeBackend for BothJudge {
    fn judge<'a>(&'a self, ctx: &'a JudgeContext) -> JudgeFuture<'a> {
        Box::pin(async move {
            let oracle = sim::oracle_judge(ctx);
            let mut outcome = self.llm.judge_with(ctx).await;
            if matches!(outcome.source, VerdictSource::Llm | VerdictSource::Cache) {
                let counters = self.llm.counters();
                JudgeCounters::bump(&counters.compared);
                if outcome.verdict.useful == oracle.useful {
                    JudgeCounters::bump(&counters.agree_useful);
                }
                if same_answer(&outcome.verdict.answer, &oracle.answer) {
                    JudgeCounters::bump(&counters.agree_answer);
                }
            }
            outcome.oracle = Some(oracle);
            outcome
        })
    }

    fn stats(&self) -> JudgeStats {
        self.llm.stats()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum JudgeBuildError {
    #[error("judge mode {mode:?}: {source}")]
    OpenAi {
        mode: JudgeMode,
        source: OpenAiConnectError,
    },
}

/// Builds the configured backend; the HTTP backends check their servers first.
pub async fn build_judge(cfg: &JudgeConfig) -> Result<Arc<dyn JudgeBackend>, JudgeBuildError> {
    let connect = || async {
        OpenAiJudge::connect(&cfg.openai)
            .await
            .map_err(|source| JudgeBuildError::OpenAi {
                mode: cfg.mode,
                source,
            })
    };
    Ok(match cfg.mode {
        JudgeMode::Oracle => Arc::new(OracleJudge::new()),
        JudgeMode::OpenAi => Arc::new(connect().await?),
        JudgeMode::Both => Arc::new(BothJudge::new(connect().await?)),
    })
}

pub(crate) fn elapsed_us(since: Instant) -> u64 {
    u64::try_from(since.elapsed().as_micros()).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn oracle_backend_answers_and_counts() {
        let judge = OracleJudge::new();
        let ctx = crate::fixtures::two_bowls_context();
        let rt = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap();
        let outcome = rt.block_on(judge.judge(&ctx));
        assert_eq!(outcome.verdict, sim::oracle_judge(&ctx));
        assert_eq!(outcome.source, VerdictSource::Oracle);
        let stats = judge.stats();
        assert_eq!(
            (stats.requests, stats.answered, stats.from_oracle),
            (1, 1, 1)
        );
    }

    #[test]
    fn answers_compare_loosely() {
        assert!(same_answer("Yes.", "yes"));
        assert!(same_answer("It's on the  sofa", "its on the sofa"));
        assert!(!same_answer("No.", "yes"));
    }

    #[test]
    fn config_names_its_modes() {
        let cfg: JudgeConfig = serde_json::from_str(r#"{"mode": "both"}"#).unwrap();
        assert_eq!(cfg.mode, JudgeMode::Both);
        let cfg: JudgeConfig = serde_json::from_str(r#"{"mode": "openai"}"#).unwrap();
        assert_eq!(cfg.mode, JudgeMode::OpenAi);
        assert!(serde_json::from_str::<JudgeConfig>(r#"{"mode": "gpt"}"#).is_err());
        assert!(serde_json::from_str::<JudgeConfig>(r#"{"moed": "oracle"}"#).is_err());
    }
}
