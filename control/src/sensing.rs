//! Limited sensing: which obstacles and peers a follower takes into account.
//!
//! An obstacle is sensed when its *surface* (the safety sphere) is within the
//! radius: `|p_ob − p| − d_ob ≤ radius`. A peer is sensed when its centre is:
//! `|p_j − p| ≤ radius`. `None` means unlimited sensing. Non-finite entries are
//! never sensed.

use state::{FollowerState, ObstacleState, V3};

/// Is the obstacle within the sensing radius?
#[inline]
pub fn senses_obstacle(p: &V3, ob: &ObstacleState, radius: Option<f64>) -> bool {
    let finite =
        ob.p.iter()
            .chain(ob.v.iter())
            .chain(ob.a.iter())
            .all(|x| x.is_finite())
            && ob.radius.is_finite();
    finite
        && match radius {
            None => true,
            Some(r) => (ob.p - p).norm() - ob.radius <= r,
        }
}

/// Is the peer within the sensing radius?
#[inline]
pub fn senses_peer(p: &V3, peer: &FollowerState, radius: Option<f64>) -> bool {
    let finite = peer.p.iter().chain(peer.v.iter()).all(|x| x.is_finite());
    finite
        && match radius {
            None => true,
            Some(r) => (peer.p - p).norm() <= r,
        }
}

/// The sensed obstacles with their ids (index in the scenario), in input order.
pub fn sensed_obstacles<'a>(
    p: &'a V3,
    obstacles: &'a [ObstacleState],
    radius: Option<f64>,
) -> impl Iterator<Item = (usize, &'a ObstacleState)> + 'a {
    obstacles
        .iter()
        .enumerate()
        .filter(move |(_, ob)| senses_obstacle(p, ob, radius))
}

/// The sensed peers with their ids (0-based follower index), in input order.
pub fn sensed_peers<'a>(
    p: &'a V3,
    peers: &'a [FollowerState],
    radius: Option<f64>,
) -> impl Iterator<Item = (usize, &'a FollowerState)> + 'a {
    peers
        .iter()
        .enumerate()
        .filter(move |(_, q)| senses_peer(p, q, radius))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ob(x: f64, r: f64) -> ObstacleState {
        ObstacleState {
            p: V3::new(x, 0.0, 0.0),
            v: V3::zeros(),
            a: V3::zeros(),
            radius: r,
        }
    }

    #[test]
    fn obstacle_surface_distance() {
        let p = V3::zeros();
        assert!(senses_obstacle(&p, &ob(10.0, 3.0), Some(7.0)));
        assert!(!senses_obstacle(&p, &ob(10.0, 3.0), Some(6.9)));
        assert!(senses_obstacle(&p, &ob(1e6, 3.0), None));
        assert!(!senses_obstacle(&p, &ob(f64::NAN, 3.0), None));
        let obs = [ob(10.0, 3.0), ob(20.0, 1.0), ob(5.0, 0.5)];
        let ids: Vec<(usize, f64)> = sensed_obstacles(&p, &obs, Some(8.0))
            .map(|(id, o)| (id, o.p.x))
            .collect();
        assert_eq!(ids, vec![(0, 10.0), (2, 5.0)]);
    }

    #[test]
    fn peer_centre_distance() {
        let p = V3::zeros();
        let q = FollowerState {
            p: V3::new(3.0, 4.0, 0.0),
            v: V3::zeros(),
        };
        assert!(senses_peer(&p, &q, Some(5.0)));
        assert!(!senses_peer(&p, &q, Some(4.99)));
        assert_eq!(sensed_peers(&p, &[q], None).count(), 1);
    }
}
