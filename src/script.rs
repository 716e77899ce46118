//! Task scripts for headless runs: comma-separated `train`, `test`, `undo`, `done`, each
//! optionally repeated with `*N` — `train*10,test,undo,test`.

use l2d_agent::messages::Task;

/// A task script that failed to parse: the message points at the bad token.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
#[error(
    "bad task script {script:?}: {what} at {token:?} (token {position}); expected train, test, undo or done, optionally with *N, separated by commas"
)]
pub struct ScriptError {
    /// The whole script.
    pub script: String,
    /// The offending token.
    pub token: String,
    /// The token's 1-based position in the script.
    pub position: usize,
    /// What is wrong with it.
    pub what: String,
}

/// Parse a task script into the tasks it names, in order.
pub fn parse(script: &str) -> Result<Vec<Task>, ScriptError> {
    let mut tasks = Vec::new();
    let err = |token: &str, position: usize, what: &str| ScriptError {
        script: script.to_string(),
        token: token.to_string(),
        position,
        what: what.to_string(),
    };
    for (i, raw) in script.split(',').enumerate() {
        let token = raw.trim();
        let position = i + 1;
        if token.is_empty() {
            return Err(err(raw, position, "empty task"));
        }
        let (name, count) = match token.split_once('*') {
            Some((name, n)) => {
                let n: usize = n
                    .trim()
                    .parse()
                    .map_err(|_| err(token, position, "bad repetition count"))?;
                if n == 0 {
                    return Err(err(token, position, "repetition count must be at least 1"));
                }
                (name.trim(), n)
            }
            None => (token, 1),
        };
        let task = match name {
            "train" => Task::Train,
            "test" => Task::Test,
            "undo" => Task::Undo,
            "done" => Task::Done,
            _ => return Err(err(token, position, "unknown task")),
        };
        tasks.extend(std::iter::repeat_n(task, count));
    }
    Ok(tasks)
}

#[cfg(test)]
mod tests {
    use super::*;
    use Task::*;

    #[test]
    fn repetitions_and_every_task() {
        assert_eq!(
            parse("train*3,test").unwrap(),
            vec![Train, Train, Train, Test]
        );
        assert_eq!(parse(" undo , done ").unwrap(), vec![Undo, Done]);
        assert_eq!(parse("test*1").unwrap(), vec![Test]);
    }

    #[test]
    fn errors_point_at_the_bad_token() {
        let e = parse("train*2,trian,test").unwrap_err();
        assert_eq!((e.token.as_str(), e.position), ("trian", 2));
        assert!(
            e.to_string()
                .contains("unknown task at \"trian\" (token 2)"),
            "{e}"
        );
        let e = parse("train*x").unwrap_err();
        assert_eq!(e.what, "bad repetition count");
        let e = parse("train*0").unwrap_err();
        assert!(e.what.contains("at least 1"));
        let e = parse("train,,test").unwrap_err();
        assert_eq!((e.what.as_str(), e.position), ("empty task", 2));
        assert_eq!(parse("").unwrap_err().what, "empty task");
        assert_eq!(parse("train*-1").unwrap_err().what, "bad repetition count");
    }
}
