//! The other daemons on the network, as this one sees them through their liveliness tokens:
//! which nodes are up (`<prefix>/nodes/<node>/<zid>`) and which node owns which session
//! (`<prefix>/sessions/<session>/<node>`). It decides who answers a request no key
//! addresses: the owner of its session; for a session nobody owns, the first live node by
//! name (so an unknown session gets one `unknown_session`, not one per daemon); for a
//! create, the node with the fewest sessions, ties by name. Every daemon applies the same
//! rule to the same tokens, so exactly one answers once the tokens have spread.

use std::collections::{BTreeMap, HashMap};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// What the tokens say.
#[derive(Debug, Default)]
struct View {
    /// Live nodes other than this one, with how many tokens each holds under its name (one,
    /// unless two daemons claim one name).
    nodes: BTreeMap<String, usize>,
    /// Owners of each session other than this node, with how many tokens each holds for it:
    /// a node restarting at once declares its sessions' tokens again before the network has
    /// taken its old ones away, so one node's token may be there twice for a moment.
    owners: HashMap<String, BTreeMap<String, usize>>,
    /// The last other node seen to own each session, and when its token went (if it did):
    /// while the session is unowned and that node is down, gone with it, the session is that
    /// node's, waiting for it to come back.
    last: HashMap<String, (String, Option<Instant>)>,
    /// When each node that went down did.
    down_at: HashMap<String, Instant>,
}

/// How far apart a session's token and its node's may go for the session to count as gone
/// with its node (a crash takes them in any order) rather than deleted before.
const GONE_TOGETHER: Duration = Duration::from_secs(1);

/// Whether a session token of `node` that went at `went` went with its node: the node is
/// down, and went less than [`GONE_TOGETHER`] after the token.
fn gone_with_node(
    nodes: &BTreeMap<String, usize>,
    down_at: &HashMap<String, Instant>,
    node: &str,
    went: Instant,
) -> bool {
    !nodes.contains_key(node)
        && down_at
            .get(node)
            .is_some_and(|node_went| went + GONE_TOGETHER >= *node_went)
}

impl View {
    /// Forgets the sessions whose token went more than [`GONE_TOGETHER`] before their node
    /// did, or while it is still up: deleted. What is left is bounded by the sessions of
    /// the nodes that are down (and those that just went).
    fn forget_deleted(&mut self) {
        let View {
            nodes,
            last,
            down_at,
            ..
        } = self;
        last.retain(|_, (node, went)| match *went {
            None => true,
            Some(went) if nodes.contains_key(node.as_str()) => went.elapsed() <= GONE_TOGETHER,
            // A node not yet seen going: kept until it is.
            Some(went) => {
                !down_at.contains_key(node.as_str()) || gone_with_node(nodes, down_at, node, went)
            }
        });
    }
}

/// This daemon's view of the others.
#[derive(Debug)]
pub(crate) struct Cluster {
    node: String,
    view: Mutex<View>,
}

/// A token that appeared or went away.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Change {
    /// Declared.
    Up,
    /// Undeclared, or its daemon is gone.
    Down,
}

impl Cluster {
    /// The view of node `node`, knowing no other daemon yet.
    pub(crate) fn new(node: &str) -> Self {
        Self {
            node: node.to_string(),
            view: Mutex::new(View::default()),
        }
    }

    /// This daemon's node name.
    pub(crate) fn node(&self) -> &str {
        &self.node
    }

    fn view(&self) -> std::sync::MutexGuard<'_, View> {
        self.view.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A node token of `node` changed (this node's own are ignored).
    pub(crate) fn node_token(&self, node: &str, change: Change) {
        if node == self.node {
            return;
        }
        let mut v = self.view();
        let n = v.nodes.entry(node.to_string()).or_insert(0);
        let was = *n;
        match change {
            Change::Up => *n += 1,
            Change::Down => *n = n.saturating_sub(1),
        }
        let now = *n;
        if now == 0 {
            v.nodes.remove(node);
        }
        match (was, now) {
            (0, 1) => tracing::info!(other = node, "another daemon is up"),
            (1, 0) => {
                tracing::info!(other = node, "another daemon is gone");
                v.down_at.insert(node.to_string(), Instant::now());
            }
            _ => {}
        }
        v.forget_deleted();
    }

    /// A session token changed: `node` owns `session`, or no longer does (this node's own
    /// are ignored: the registry knows what it holds).
    pub(crate) fn session_token(&self, session: &str, node: &str, change: Change) {
        if node == self.node {
            return;
        }
        tracing::debug!(session, owner = node, ?change, "session token");
        let mut v = self.view();
        let when = (change == Change::Down).then(Instant::now);
        v.last.insert(session.to_string(), (node.to_string(), when));
        if change == Change::Down {
            v.forget_deleted();
        }
        let owners = v.owners.entry(session.to_string()).or_default();
        let n = owners.entry(node.to_string()).or_insert(0);
        match change {
            Change::Up => *n += 1,
            Change::Down => *n = n.saturating_sub(1),
        }
        if *n == 0 {
            owners.remove(node);
        }
        if owners.is_empty() {
            v.owners.remove(session);
        }
    }

    /// The other nodes that own `session`, by name.
    pub(crate) fn owners(&self, session: &str) -> Vec<String> {
        self.view()
            .owners
            .get(session)
            .map(|o| o.keys().cloned().collect())
            .unwrap_or_default()
    }

    /// The node that owned `session` and is down, having gone with it, if nobody owns it now.
    /// A session whose token went while its node stayed up was deleted (and is forgotten
    /// here); a restarting node announces its sessions before its name.
    pub(crate) fn gone_owner(&self, session: &str) -> Option<String> {
        let mut v = self.view();
        if v.owners.contains_key(session) {
            return None;
        }
        let (last, went) = v.last.get(session)?.clone();
        if !went.is_some_and(|went| gone_with_node(&v.nodes, &v.down_at, &last, went)) {
            v.last.remove(session);
            return None;
        }
        Some(last)
    }

    /// The other live nodes, by name.
    pub(crate) fn others(&self) -> Vec<String> {
        self.view().nodes.keys().cloned().collect()
    }

    /// Whether this node answers a request about `session` that it does not hold: only if no
    /// other node owns it and this node is the first live one by name.
    pub(crate) fn answers_unowned(&self, session: Option<&str>) -> bool {
        let v = self.view();
        let owned = session.is_some_and(|s| v.owners.contains_key(s));
        !owned && v.nodes.keys().next().is_none_or(|first| self.node < *first)
    }

    /// Whether this node takes a create of `session` that no key addresses and that it does
    /// not hold, holding `mine` sessions itself: only if no other node owns the id and this
    /// node has the fewest sessions of the live ones, ties by name.
    pub(crate) fn takes_create(&self, session: &str, mine: usize) -> bool {
        let v = self.view();
        if v.owners.contains_key(session) {
            return false;
        }
        // Counted from the owners on each create (rare), rather than kept beside them.
        v.nodes.keys().all(|other| {
            let theirs = v.owners.values().filter(|o| o.contains_key(other)).count();
            (mine, self.node.as_str()) < (theirs, other.as_str())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_owned_session_is_answered_by_its_owner_alone() {
        let a = Cluster::new("a");
        let b = Cluster::new("b");
        a.node_token("b", Change::Up);
        b.node_token("a", Change::Up);
        // Nobody owns s1: the first node by name answers, once.
        assert!(a.answers_unowned(Some("s1")));
        assert!(!b.answers_unowned(Some("s1")));
        // b owns s1: a stays silent (b answers because it holds it).
        a.session_token("s1", "b", Change::Up);
        assert!(!a.answers_unowned(Some("s1")));
        assert_eq!(a.owners("s1"), vec!["b".to_string()]);
        // Requests that name no session (a malformed one) are answered once too.
        assert!(a.answers_unowned(None) && !b.answers_unowned(None));
        // b goes away: its tokens go with it.
        a.session_token("s1", "b", Change::Down);
        a.node_token("b", Change::Down);
        assert!(a.answers_unowned(Some("s1")));
        assert!(a.others().is_empty() && a.owners("s1").is_empty());
    }

    #[test]
    fn a_create_goes_to_the_node_with_fewest_sessions_ties_by_name() {
        let views: Vec<Cluster> = ["a", "b", "c"].iter().map(|n| Cluster::new(n)).collect();
        for v in &views {
            for n in ["a", "b", "c"] {
                v.node_token(n, Change::Up);
            }
        }
        // a holds 2 sessions, b 1, c 1: b takes it (fewest, then by name).
        let held = [("a", 2), ("b", 1), ("c", 1)];
        for w in &views {
            for (n, k) in held {
                for i in 0..k {
                    w.session_token(&format!("{n}{i}"), n, Change::Up);
                }
            }
        }
        let takers: Vec<&str> = views
            .iter()
            .zip(held)
            .filter(|(v, (_, mine))| v.takes_create("new", *mine))
            .map(|(v, _)| v.node())
            .collect();
        assert_eq!(takers, vec!["b"]);
        // An id another node owns is nobody's create (its owner answers session_exists).
        assert!(!views[1].takes_create("a0", 1));
    }

    #[test]
    fn own_tokens_and_repeated_tokens_do_not_count_twice() {
        let a = Cluster::new("a");
        a.node_token("a", Change::Up);
        a.session_token("s", "a", Change::Up);
        assert!(a.others().is_empty() && a.owners("s").is_empty());
        // Two daemons claiming the name b: b stays live until both are gone.
        a.node_token("b", Change::Up);
        a.node_token("b", Change::Up);
        a.node_token("b", Change::Down);
        assert_eq!(a.others(), vec!["b".to_string()]);
        a.node_token("b", Change::Down);
        assert!(a.others().is_empty());
        // A session token seen twice counts once towards its node's sessions.
        a.node_token("c", Change::Up);
        a.session_token("s", "c", Change::Up);
        a.session_token("s", "c", Change::Up);
        assert!(a.takes_create("t", 1), "c holds 1 and a 1: a by name");
        assert!(!a.takes_create("t", 2));
    }

    #[test]
    fn a_node_back_before_its_old_tokens_went_still_owns_its_sessions() {
        // The order seen in a full e2e run: b killed and restarted at once, its old session
        // token's removal reaching a after the new one's declaration.
        let a = Cluster::new("a");
        a.node_token("b", Change::Up);
        a.session_token("s", "b", Change::Up);
        a.node_token("b", Change::Down);
        a.session_token("s", "b", Change::Up);
        a.session_token("s", "b", Change::Down);
        assert_eq!(a.owners("s"), vec!["b".to_string()]);
        assert!(!a.answers_unowned(Some("s")), "b's to answer");
        assert!(!a.takes_create("s", 0), "b's id");
        a.session_token("s", "b", Change::Down);
        assert!(a.owners("s").is_empty());
    }

    #[test]
    fn a_session_whose_owner_is_down_is_its_until_it_is_back_without_it() {
        let a = Cluster::new("a");
        a.node_token("b", Change::Up);
        a.session_token("s", "b", Change::Up);
        assert_eq!(a.gone_owner("s"), None, "owned");
        // b dies (its tokens go, in either order): s is b's, waiting for it.
        a.session_token("s", "b", Change::Down);
        a.node_token("b", Change::Down);
        assert_eq!(a.gone_owner("s"), Some("b".to_string()));
        assert_eq!(a.gone_owner("never-seen"), None);
        // b restarts: its sessions' tokens come before its name.
        a.session_token("s", "b", Change::Up);
        a.node_token("b", Change::Up);
        assert_eq!(a.gone_owner("s"), None);
        // b deletes s while up: s is nobody's, and forgotten.
        a.session_token("s", "b", Change::Down);
        assert_eq!(a.gone_owner("s"), None);
        a.node_token("b", Change::Down);
        assert_eq!(a.gone_owner("s"), None, "forgotten once found deleted");
    }
}
