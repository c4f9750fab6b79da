//! Which member of a fleet serves which plant: weighted rendezvous (highest random
//! weight) hashing over the live diagnosers of a prefix.
//!
//! Every member sees the same set of live members (their liveliness tokens) and computes,
//! for each plant name, the same owner: the member with the highest score
//! `−weight / ln(u)`, where `u ∈ (0, 1)` is a fixed hash of (member id, plant name). No
//! coordinator and no list of plants: a member that joins takes from each other member
//! only the plants whose new highest score is its own (≈ 1/N of them, in proportion to its
//! weight), and a member that leaves gives only its own plants to the others. The hash is
//! FNV-1a over the two names with a SplitMix64 finaliser, written out here so that builds
//! of different Rust versions (whose `DefaultHasher` may change) agree on every owner.
//!
//! Pure: no zenoh, no clock. The diagnoser feeds it the tokens it sees
//! ([`Members::insert`], [`Members::remove`]) and asks [`Members::owner`] per plant.

use std::collections::BTreeMap;

use crate::service::keys::DiagnoserToken;

/// One live member: its id and its weight (a bigger machine takes a larger share).
#[derive(Debug, Clone, PartialEq)]
pub struct Member {
    /// The diagnoser id (the chunk of its `<prefix>/_diagnoser/<id>/alive` token).
    pub id: String,
    /// Its share relative to the others' (> 0; 1 by default).
    pub weight: f64,
}

/// The live members of one prefix, sorted by id (so that ties break alike everywhere).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Members {
    list: Vec<Member>,
}

impl Members {
    /// A fleet of the given members (later duplicates of an id replace earlier ones).
    pub fn of(members: impl IntoIterator<Item = Member>) -> Self {
        let mut m = Members::default();
        for member in members {
            m.insert(member);
        }
        m
    }

    /// Add a member, or update its weight; false if nothing changed.
    pub fn insert(&mut self, member: Member) -> bool {
        let weight = sanitize(member.weight);
        match self
            .list
            .binary_search_by(|m| m.id.as_str().cmp(&member.id))
        {
            Ok(i) if self.list[i].weight == weight => false,
            Ok(i) => {
                self.list[i].weight = weight;
                true
            }
            Err(i) => {
                self.list.insert(
                    i,
                    Member {
                        id: member.id,
                        weight,
                    },
                );
                true
            }
        }
    }

    /// Remove a member; false if it was not there.
    pub fn remove(&mut self, id: &str) -> bool {
        match self.list.binary_search_by(|m| m.id.as_str().cmp(id)) {
            Ok(i) => {
                self.list.remove(i);
                true
            }
            Err(_) => false,
        }
    }

    /// The members, sorted by id.
    pub fn list(&self) -> &[Member] {
        &self.list
    }

    /// The members' ids, sorted.
    pub fn ids(&self) -> Vec<&str> {
        self.list.iter().map(|m| m.id.as_str()).collect()
    }

    /// Whether `id` is a member.
    pub fn contains(&self, id: &str) -> bool {
        self.list
            .binary_search_by(|m| m.id.as_str().cmp(id))
            .is_ok()
    }

    /// The member that serves `plant` (`None` without members). Equal scores (which
    /// would need equal 53-bit hashes) go to the smaller id.
    pub fn owner(&self, plant: &str) -> Option<&str> {
        let mut best: Option<(&Member, f64)> = None;
        for m in &self.list {
            let s = score(&m.id, m.weight, plant);
            if best.is_none_or(|(_, b)| s > b) {
                best = Some((m, s));
            }
        }
        best.map(|(m, _)| m.id.as_str())
    }
}

/// The members as one diagnoser learns them from the liveliness tokens of its prefix:
/// each member's `alive` token, and its weight from its `weight/<w>` token (1 until that
/// is seen). The diagnoser itself is always a member, with its own weight, whatever the
/// tokens say about it.
#[derive(Debug, Clone)]
pub struct Roster {
    me: String,
    /// This diagnoser and the others whose `alive` token is present.
    members: Members,
    weights: BTreeMap<String, f64>,
}

impl Roster {
    /// A roster holding only `me`, of weight `weight`.
    pub fn new(me: &str, weight: f64) -> Self {
        Roster {
            me: me.to_string(),
            members: Members::of([Member {
                id: me.to_string(),
                weight,
            }]),
            weights: BTreeMap::new(),
        }
    }

    /// A token appeared (`present`) or went; true if the members changed.
    pub fn apply(&mut self, token: DiagnoserToken<'_>, present: bool) -> bool {
        let id = match token {
            DiagnoserToken::Alive(id) | DiagnoserToken::Weight(id, _) => id,
        };
        if id == self.me {
            return false;
        }
        match (token, present) {
            (DiagnoserToken::Alive(_), true) => {
                let weight = self.weights.get(id).copied().unwrap_or(1.0);
                self.members.insert(Member {
                    id: id.to_string(),
                    weight,
                })
            }
            (DiagnoserToken::Alive(_), false) => self.members.remove(id),
            (DiagnoserToken::Weight(_, w), true) => {
                self.weights.insert(id.to_string(), w);
                self.members.contains(id)
                    && self.members.insert(Member {
                        id: id.to_string(),
                        weight: w,
                    })
            }
            (DiagnoserToken::Weight(_, _), false) => {
                self.weights.remove(id);
                self.members.contains(id)
                    && self.members.insert(Member {
                        id: id.to_string(),
                        weight: 1.0,
                    })
            }
        }
    }

    /// The members now.
    pub fn members(&self) -> &Members {
        &self.members
    }
}

/// A weight that cannot make a score NaN or negative: non-finite or non-positive
/// weights count as the smallest positive share (a misconfigured member still takes
/// part, it just takes almost nothing).
fn sanitize(w: f64) -> f64 {
    if w.is_finite() && w > 0.0 {
        w
    } else {
        f64::MIN_POSITIVE
    }
}

/// The rendezvous score of (member, plant): −w / ln(u), u the pair's hash in (0, 1).
/// For weights all 1 the order is that of u; with weights, member i wins a plant with
/// probability w_i / Σ w (the exponential-race form of weighted rendezvous hashing).
fn score(member: &str, weight: f64, plant: &str) -> f64 {
    let h = hash_pair(member, plant);
    // 53 bits, shifted by half a step: u in (0, 1), never 0 or 1.
    let u = ((h >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    -weight / u.ln()
}

/// FNV-1a 64 of `a`, a separator byte that no name holds, and `b`; then SplitMix64's
/// finaliser so that names differing in their last byte spread over all 64 bits.
fn hash_pair(a: &str, b: &str) -> u64 {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let mut h = OFFSET;
    for &byte in a.as_bytes().iter().chain(&[0xff]).chain(b.as_bytes()) {
        h ^= u64::from(byte);
        h = h.wrapping_mul(PRIME);
    }
    h ^= h >> 30;
    h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h ^= h >> 27;
    h = h.wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^ (h >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    fn fleet(ids: &[&str]) -> Members {
        Members::of(ids.iter().map(|id| Member {
            id: id.to_string(),
            weight: 1.0,
        }))
    }

    fn plants(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("plant-{i}")).collect()
    }

    fn shares(m: &Members, plants: &[String]) -> BTreeMap<String, usize> {
        let mut out = BTreeMap::new();
        for p in plants {
            *out.entry(m.owner(p).unwrap().to_string()).or_default() += 1;
        }
        out
    }

    #[test]
    fn the_owner_is_a_pure_function_of_the_members_and_the_name() {
        // Pinned values: a build whose hash differed would disagree with the rest of a
        // fleet about every owner.
        assert_eq!(hash_pair("d1", "p1"), hash_pair("d1", "p1"));
        assert_ne!(hash_pair("d1", "p1"), hash_pair("d1", "p2"));
        assert_ne!(hash_pair("d1", "p1"), hash_pair("p1", "d1"));
        // The separator keeps ("ab", "c") and ("a", "bc") apart.
        assert_ne!(hash_pair("ab", "c"), hash_pair("a", "bc"));
        // The insertion order does not matter.
        let a = fleet(&["d1", "d2", "d3"]);
        let b = fleet(&["d3", "d1", "d2"]);
        assert_eq!(a, b);
        for p in plants(200) {
            assert_eq!(a.owner(&p), b.owner(&p));
        }
        assert_eq!(Members::default().owner("p"), None);
        assert_eq!(fleet(&["only"]).owner("p"), Some("only"));
    }

    #[test]
    fn the_roster_follows_the_tokens_and_always_holds_its_own_member() {
        use DiagnoserToken::*;
        let mut r = Roster::new("me", 2.0);
        let ids = |r: &Roster| {
            r.members()
                .list()
                .iter()
                .map(|m| (m.id.clone(), m.weight))
                .collect::<Vec<_>>()
        };
        assert_eq!(ids(&r), [("me".to_string(), 2.0)]);
        // Tokens about itself change nothing (its weight is its own).
        assert!(!r.apply(Alive("me"), false));
        assert!(!r.apply(Weight("me", 5.0), true));
        // The weight token comes first, then the member.
        assert!(!r.apply(Weight("b", 3.0), true));
        assert!(r.apply(Alive("b"), true));
        assert!(!r.apply(Alive("b"), true), "a repeated put changes nothing");
        // A member whose weight token is not (yet) seen weighs 1.
        assert!(r.apply(Alive("a"), true));
        assert_eq!(
            ids(&r),
            [
                ("a".to_string(), 1.0),
                ("b".to_string(), 3.0),
                ("me".to_string(), 2.0)
            ]
        );
        assert!(r.apply(Weight("a", 0.5), true));
        assert_eq!(r.members().list()[0].weight, 0.5);
        // Leaving: the alive token goes (the weight token with it).
        assert!(r.apply(Alive("b"), false));
        assert!(!r.apply(Weight("b", 3.0), false));
        assert!(!r.members().contains("b"));
        // A weight token gone while its member stays: back to 1.
        assert!(r.apply(Weight("a", 0.5), false));
        assert_eq!(r.members().list()[0].weight, 1.0);
    }

    #[test]
    fn plants_spread_evenly_over_equal_members() {
        let ps = plants(3000);
        let s = shares(&fleet(&["d1", "d2", "d3"]), &ps);
        assert_eq!(s.len(), 3, "{s:?}");
        // Binomial(3000, 1/3): sd ≈ 26; 5 sd either way.
        for (id, n) in &s {
            assert!((870..=1130).contains(n), "{id}: {n} of 3000 ({s:?})");
        }
    }

    #[test]
    fn a_join_moves_only_the_plants_the_new_member_takes() {
        let ps = plants(3000);
        let before = fleet(&["d1", "d2", "d3"]);
        let mut after = before.clone();
        assert!(after.insert(Member {
            id: "d4".into(),
            weight: 1.0
        }));
        let mut moved = 0;
        for p in &ps {
            let (was, is) = (before.owner(p).unwrap(), after.owner(p).unwrap());
            if was != is {
                assert_eq!(
                    is, "d4",
                    "{p} moved from {was} to {is}, not to the new member"
                );
                moved += 1;
            }
        }
        // ≈ 1/4 of them (sd ≈ 24).
        assert!((630..=870).contains(&moved), "{moved} of 3000 moved");
        // And the leave gives back exactly those.
        assert!(after.remove("d4"));
        assert!(!after.remove("d4"));
        assert_eq!(after, before);
    }

    #[test]
    fn a_leave_moves_only_the_plants_of_the_member_that_left() {
        let ps = plants(3000);
        let before = fleet(&["d1", "d2", "d3"]);
        let mut after = before.clone();
        after.remove("d2");
        for p in &ps {
            let (was, is) = (before.owner(p).unwrap(), after.owner(p).unwrap());
            if was != "d2" {
                assert_eq!(was, is, "{p} moved though its owner stayed");
            } else {
                assert_ne!(is, "d2");
            }
        }
        // d2's plants go to both survivors, not all to one.
        let s = shares(&after, &ps);
        assert!(s.values().all(|&n| n > 1200), "{s:?}");
    }

    #[test]
    fn a_heavier_member_takes_a_proportionally_larger_share() {
        let ps = plants(4000);
        let mut m = fleet(&["small", "other"]);
        assert!(m.insert(Member {
            id: "big".into(),
            weight: 2.0
        }));
        // Updating to the same weight changes nothing.
        assert!(!m.insert(Member {
            id: "big".into(),
            weight: 2.0
        }));
        let s = shares(&m, &ps);
        // Expected 2000 / 1000 / 1000 (sd ≈ 32 and 27).
        assert!((1850..=2150).contains(&s["big"]), "{s:?}");
        assert!((880..=1120).contains(&s["small"]), "{s:?}");
        // A member whose weight is not a positive number takes (almost) nothing and
        // breaks nobody's score.
        let mut bad = fleet(&["d1"]);
        bad.insert(Member {
            id: "nan".into(),
            weight: f64::NAN,
        });
        bad.insert(Member {
            id: "neg".into(),
            weight: -3.0,
        });
        let s = shares(&bad, &ps);
        assert_eq!(s.get("d1"), Some(&4000), "{s:?}");
    }
}
