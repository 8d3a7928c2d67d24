; 2D pick-and-place: blocks rest on a table line (y = 0) at x poses; a gripper moves in the
; x-y plane. Continuous values (poses, grasps, configurations, trajectories) come from streams.
(define (domain pick-place-2d)
  (:requirements :strips :equality :negative-preconditions :derived-predicates
                 :existential-preconditions)
  (:predicates
    ; static, certified by streams
    (block ?b) (region ?r) (pose ?b ?p) (grasp ?b ?g) (conf ?q) (traj ?t)
    (kin ?b ?p ?g ?q) (motion ?q1 ?t ?q2) (holdingmotion ?q1 ?t ?q2 ?b ?g)
    (contained ?b ?p ?r) (cfreepose ?b ?p ?b2 ?p2) (cfreetraj ?t ?b2 ?p2)
    ; fluents
    (atpose ?b ?p) (atconf ?q) (holding ?b ?g) (handempty) (canmove)
    ; derived
    (in ?b ?r) (unsafepose ?b ?p) (unsafetraj ?t))

  (:action move-free
    :parameters (?q1 ?t ?q2)
    :precondition (and (motion ?q1 ?t ?q2) (atconf ?q1) (handempty) (canmove)
                       (not (unsafetraj ?t)))
    :effect (and (atconf ?q2) (not (atconf ?q1)) (not (canmove))))

  (:action move-holding
    :parameters (?q1 ?t ?q2 ?b ?g)
    :precondition (and (holdingmotion ?q1 ?t ?q2 ?b ?g) (atconf ?q1) (holding ?b ?g) (canmove)
                       (not (unsafetraj ?t)))
    :effect (and (atconf ?q2) (not (atconf ?q1)) (not (canmove))))

  (:action pick
    :parameters (?b ?p ?g ?q)
    :precondition (and (kin ?b ?p ?g ?q) (atpose ?b ?p) (handempty) (atconf ?q))
    :effect (and (holding ?b ?g) (canmove) (not (atpose ?b ?p)) (not (handempty))))

  (:action place
    :parameters (?b ?p ?g ?q)
    :precondition (and (kin ?b ?p ?g ?q) (holding ?b ?g) (atconf ?q)
                       (not (unsafepose ?b ?p)))
    :effect (and (atpose ?b ?p) (handempty) (canmove) (not (holding ?b ?g))))

  ; a placement collides with some block that is currently placed
  (:derived (unsafepose ?b ?p)
    (exists (?b2 ?p2) (and (atpose ?b2 ?p2) (not (= ?b ?b2)) (not (cfreepose ?b ?p ?b2 ?p2)))))

  ; a trajectory (gripper, plus the held block) sweeps through some placed block
  (:derived (unsafetraj ?t)
    (exists (?b2 ?p2) (and (atpose ?b2 ?p2) (not (cfreetraj ?t ?b2 ?p2)))))

  (:derived (in ?b ?r)
    (exists (?p) (and (contained ?b ?p ?r) (atpose ?b ?p)))))
