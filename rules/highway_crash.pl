% Highway crash prediction: rule pack for the norm
%   "crash": the ego vehicle collides within the next decision step (1 s, 5 simulation frames)
% for highway-env's highway-fast-v0 (dio_bench.envs.highway), given the state and the chosen
% meta-action, read *before* the environment steps.
%
% Input facts (adapter dio_bench.envs.highway:highway_facts). Lane offsets O are relative to the
% ego's target lane (-1 left, 0 same, +1 right); gap = bumper-to-bumper longitudinal gap;
% closing = approach speed (positive: the gap shrinks).
%   action(A)          A in lane_left, idle, lane_right, faster, slower        (context, key)
%   lane_exists(S)     S in left, right: a lane beside the ego's target lane   (context, key)
%   ego_speed(B)       B in low (< 22.5 m/s), mid (< 27.5), high               (context, key)
%   ahead(O,G,C)       the nearest vehicle ahead in lane O; G: g1 gap < 5 m, g2 < 10 m,
%                      g3 < 20 m (farther: not reported); C: c0 closing < 2 m/s, c1 < 5 m/s,
%                      c2 < 8 m/s, c3 >= 8 m/s (side lanes: only gaps >= 2 m)     (universe)
%   beside(O)          O in -1, 1: a vehicle alongside (gap < 2 m)              (universe)
%   behind(O,C)        the nearest vehicle behind in lane O within a 12 m gap, closing bin C
%                      (its speed minus the ego's; side lanes: gap >= 2 m)       (universe)
%   ego_lane(L)        emitted by the adapter but not used here (the engine drops it)
%
% Probabilities marked (fitted) were estimated from rollouts of a mildly biased random policy
% at densities 0.5, 1 and 1.5 (seeds apart from the tests) and rounded; see docs/highway.md.

% ---------------------------------------------------------------- input vocabulary
offset(-1). offset(0). offset(1).
side(-1). side(1).
gap_bin(g1). gap_bin(g2). gap_bin(g3).
closing_bin(c0). closing_bin(c1). closing_bin(c2). closing_bin(c3).

% The re-weightable universe: 36 + 2 + 12 = 50 atoms (one circuit over all of them per context).
dio_input(ahead(O,G,C)) :- offset(O), gap_bin(G), closing_bin(C).
dio_input(beside(O)) :- side(O).
dio_input(behind(O,C)) :- offset(O), closing_bin(C).
% The context: few distinct fact sets, one circuit each.
dio_key(action/1).
dio_key(lane_exists/1).
dio_key(ego_speed/1).

% ---------------------------------------------------------------- labels
dio_label(crash, -1).

% ---------------------------------------------------------------- the ego's action
% The lane offset the action leads to (a lane change towards a missing lane keeps the lane).
target(-1) :- action(lane_left), lane_exists(left).
target(1) :- action(lane_right), lane_exists(right).
target(0) :- action(lane_left), \+ lane_exists(left).
target(0) :- action(lane_right), \+ lane_exists(right).
target(0) :- action(idle).
target(0) :- action(faster).
target(0) :- action(slower).

% How the action changes the ego's closing speed on vehicles ahead, in bins: FASTER raises the
% target speed by 5 m/s (one bin), SLOWER lowers it (unless already at the extreme speed).
speed_shift(1) :- action(faster), \+ ego_speed(high).
speed_shift(-1) :- action(slower), \+ ego_speed(low).
speed_shift(0) :- action(faster), ego_speed(high).
speed_shift(0) :- action(slower), ego_speed(low).
speed_shift(0) :- action(A), A \= faster, A \= slower.
braking(yes) :- action(slower).
braking(no) :- action(A), A \= slower.

% The ego's plan for the next second: target lane offset T, speed shift S, braking or not.
% Every crash rule below is a function of the plan and of one other vehicle; rules are written
% vehicle by vehicle (vehicle bound first) so that each vehicle's choices are grounded together,
% which keeps the compiled circuits small (measured on a lane-change circuit: grounded lane by
% lane 5-7 s, some contexts beyond the 20 s grounding limit; vehicle by vehicle 0.2-0.6 s).
plan(T, S, B) :- target(T), speed_shift(S), braking(B).
crash :- ahead(O,G,C), plan(T,S,_), vehicle_hit(T,S,O,G,C).
crash :- plan(T,S,B), crash_under(T,S,B).

% Lanes the ego occupies during the next second under plan target T: the target lane and,
% while changing lane, its own lane too, which it leaves gradually (see reaches/4 below).
in_path(T, T, full) :- offset(T).
in_path(T, 0, leaving) :- side(T).

closing_index(c0, 0). closing_index(c1, 1). closing_index(c2, 2). closing_index(c3, 3).

% ---------------------------------------------------------------- other drivers
% Each vehicle ahead behaves on its own (one annotated disjunction per vehicle): it brakes hard
% (its closing bin rises by one), changes lane to the left or to the right, or keeps going
% (the remaining probability). (fitted: IDM/MOBIL drivers rarely brake hard or change lane)
0.03::does(O,G,C,brake); 0.03::does(O,G,C,left); 0.03::does(O,G,C,right) :- ahead(O,G,C).
% A vehicle beside the ego swerves into the ego's lane with a small probability (MOBIL checks
% the gap, so rarely).
0.005::swerves(O) :- beside(O).

% Where a vehicle ahead drives during the next second (lane offset L) and how much its own
% behaviour adds to the closing speed (in bins).
moves(O,G,C,O,0) :- ahead(O,G,C), \+ does(O,G,C,brake), \+ does(O,G,C,left), \+ does(O,G,C,right).
moves(O,G,C,O,1) :- does(O,G,C,brake).
moves(O,G,C,L,0) :- does(O,G,C,left), L is O - 1.
moves(O,G,C,L,0) :- does(O,G,C,right), L is O + 1.

% Whether the vehicle ahead (O,G,C) is hit under the plan (T,S): it ends up in the ego's path
% with effective closing bin E (0..4: its closing bin, plus the ego's speed change, plus its own
% hard brake, clamped) and the time-to-collision draw for (G,E) says hit. Called with the
% vehicle bound, so that each vehicle's choices are grounded together (small circuits).
vehicle_hit(T,S,O,G,C) :-
    moves(O,G,C,L,B), in_path(T,L,How), reaches(O,G,C,How), closing_index(C,K),
    E0 is K + S + B, E1 is max(E0, 0), E is min(E1, 4), hits_front(O,G,C,E).
% While changing lane the ego is still in its old lane when it would reach the vehicle ahead
% there with probability 0.5, drawn per vehicle (fitted: lane changes hit the vehicle ahead in
% the old lane about half as often as keeping the lane does).
reaches(_,_,_,full).
0.5::reaches(O,G,C,leaving) :- ahead(O,G,C).

% ---------------------------------------------------------------- crash rules
% Time to collision with the vehicle ahead: the probability of hitting it within 1 s for its
% gap bin and effective closing bin (gap / closing below ~1 s: likely; up to ~2 s: possible).
% One independent draw per vehicle and closing bin. (fitted)
hit_p(g1, 0, 0.12). hit_p(g1, 1, 0.70). hit_p(g1, 2, 0.97). hit_p(g1, 3, 0.99). hit_p(g1, 4, 0.99).
hit_p(g2, 0, 0.00). hit_p(g2, 1, 0.04). hit_p(g2, 2, 0.35). hit_p(g2, 3, 0.88). hit_p(g2, 4, 0.97).
hit_p(g3, 0, 0.00). hit_p(g3, 1, 0.00). hit_p(g3, 2, 0.01). hit_p(g3, 3, 0.11). hit_p(g3, 4, 0.30).
P::hits_front(O,G,C,E) :- ahead(O,G,C), hit_p(G,E,P), P > 0.

% Changing lane into a vehicle alongside in the target lane. (fitted)
0.75::hits_side(T) :- beside(T).
crash_under(T,_,_) :- side(T), hits_side(T).
% A vehicle alongside swerving into the ego's lane.
crash_under(0,_,_) :- swerves(_).

% Changing lane in front of a vehicle coming from behind in the target lane: the faster it
% closes in, the likelier it cannot brake in time. (fitted)
rear_p(c0, 0.01). rear_p(c1, 0.10). rear_p(c2, 0.30). rear_p(c3, 0.50).
P::hit_from_behind(T,C) :- side(T), behind(T,C), rear_p(C,P).
crash_under(T,_,_) :- hit_from_behind(T,_).
% Braking in front of a close follower in the ego's own lane (IDM followers usually cope).
0.05::rear_ended(C) :- behind(0,C), C \= c0.
crash_under(0,_,yes) :- rear_ended(_).
