# Levers on the precision gap (issue 26, item 2), each a set of overrides over params.yaml run through the
# pipeline's own stages by scripts/campaign.py (scripts/precision.py writes the profiles and runs them):
#   .venv/bin/python scripts/precision.py run paper --methods vggt_dp state --hours 2
#   .venv/bin/python scripts/precision.py summary
# Every lever trains each method for the task's ten-task budget (results/ten-task/budget/budget.json), on
# two training seeds, and rolls the final EMA snapshot out (nothing is chosen, so nothing is biased) on the
# 20 seeds 500000.. (no other protocol scores them) and on the first 10 demo seeds; pooled: 40 episodes and
# 20 demo episodes a cell. A lever that changes only `eval` keys reuses the trained policies of `default`.
default: paper               # the lever whose cells go to summary.json (the paper's design)
tasks: [reach-v3, stick-pull-v3, pick-out-of-hole-v3]
base:
  pipeline: {demo_methods: [dp, dp3, state]}   # every method can run (the CPU default leaves DP3 out)
  train: {seeds: [0, 1], threads: 1}   # one thread each: two campaign processes share the two cores
  encoder: {threads: 1}
  eval: {snapshots: 1, top_k: 1, n_episodes: 20, seed: 500000, demo_episodes: 10, check_episodes: 0,
         diagnostics: false, video_episodes: 2}
# designs run on more than one pair of seeds, pooled by `summary` (pooled.json, levers.md): 80 episodes a cell
replications:
  paper: [paper, seeds_23]
  position_embed: [position_embed, position_embed_seeds_23]
  goal_frames_only: [goal_frames_only, goal_frames_only_seeds_23]
  goal_object_frames_only: [goal_object_frames_only, goal_object_frames_only_seeds_23]
levers:
  paper: {}
  # closed-loop correction: the same weights, replanning every 4 or 2 env steps instead of 8
  replan_4: {eval: {n_action_steps: 4}}
  replan_2: {eval: {n_action_steps: 2}}
  # which aggregator layer feeds the projector: the middle one (VGGT's heads read intermediate layers too)
  layer_1: {encoder: {layer: 1}}
  # a fourth view from the gripper (the grasp happens there; DP keeps corner2, the state policy sees no image)
  views_gripper: {env: {cameras: [corner, corner2, corner3, gripperPOV]}}
  # token pruning at this scale: more dropped in training (also the cheaper step of item 3), and none
  prune_875: {methods: {vggt_dp: {prune_ratio: 0.875}}}
  prune_0: {methods: {vggt_dp: {prune_ratio: 0.0}}}
  # the proprioception reconstruction loss: off, and ten times weaker
  proprio_0: {methods: {vggt_dp: {proprio_loss_weight: 0.0}}}
  proprio_01: {methods: {vggt_dp: {proprio_loss_weight: 0.1}}}
  # the projector's size against its cost: half the width
  width_64: {methods: {vggt_dp: {width: 64}}}
  # the goal is a few pixels (pick-out-of-hole: 2-6 at 112 px), and failing episodes grasp and lift but end
  # 12-16 cm from it: twice the resolution (4x the goal's pixels, 256 patches a view), with 87.5 % pruned so the
  # projector sees the default's 32 patches a view (its cost); compare with prune_875 for the resolution alone
  res_224: {env: {image_size: 224}, encoder: {image_size: 224}, methods: {vggt_dp: {prune_ratio: 0.875}}}
  # item 3, a cheaper step: each view's 8 x 8 patch grid average-pooled 2 x 2 (16 patches, 8 kept in training, so
  # every region of the view still reaches the projector, unlike prune_875's random 8 of 64) at half the width
  # (0.42x the state method's samples/s as built, against the default's 0.22x: the methods benchmark, 2026-12-21)
  pool_2_width_64: {methods: {vggt_dp: {patch_pool: 2, width: 64}}}
  # augmentation, as DP's random crops: 4 more token copies of every demo frame, its views shifted by up to
  # 6 px; training draws one of the 5 per sample and frame (evaluation sees the views as rendered)
  shift_6: {augment: {shifted_copies: 4, shift_px: 6}}
  # a diagnostic, not a candidate default (the paper's protocol is 10 demos): pick-out-of-hole's visual policies
  # succeed where a new goal lies near one of the ten demos' goals and never 7 cm or more from all of them
  # (goal_coverage/), so four times the demos covers the goals more densely; every demo seed is replayed, so
  # scripts/goal_coverage.py knows every demo's goal (the evaluation takes about twice the default's)
  demos_40: {demos: {n_episodes: 40}, eval: {demo_episodes: 40}}
  # fresh evaluation seeds (600000..), scored by no lever before: the default's policies rolled out there, a check
  # of its rates and goal bands away from the seeds the levers were read on (and the first state cell that keeps
  # its episode table, so goal_coverage can band the state policy too)
  fresh_seeds: {eval: {seed: 600000}}
  # where in the view a token sits: centring takes each slot's static part away, which is where the aggregator's
  # tokens carry their position, so the projector sees each view's tokens as a set and its mean cannot say which
  # patch the goal marker changed (failures grasp and lift but end 12-16 cm from the goal); a learned embedding
  # per view and slot gives the position back, for one gather and add a step (the methods benchmark)
  position_embed: {methods: {vggt_dp: {position_embed: true}}}
  # a replication on training seeds nothing was read on (2 and 3) and fresh evaluation seeds (600000..): on reach
  # position_embed replayed 19/20 demos against the default's 14/20 (inside the intervals, on seeds 0 and 1);
  # the two levers below train the default and position_embed anew, so the four seeds pooled can tell them apart
  seeds_23: {train: {seeds: [2, 3]}, eval: {seed: 600000}}
  position_embed_seeds_23: {methods: {vggt_dp: {position_embed: true}}, train: {seeds: [2, 3]}, eval: {seed: 600000}}
  # issue "A visual policy that reaches goals its demos never showed", item 3: is the patch grid too coarse, or is
  # the position lost in pooling? Attention pooling alone (the control), then each head's weighted mean of the
  # kept patches' centres appended to its pooled value (coordinate-aware pooling)
  pool_attention: {methods: {vggt_dp: {pool: attention}}}
  pool_coordinates: {methods: {vggt_dp: {pool: attention, pool_coordinates: true}}}
  # item 1, goal keypoints from pixels: a convolutional stem over each view's rgb (a 56 x 56 map at 112 px) whose
  # 8 soft-argmax points join the condition beside the pooled tokens; in training the first is pulled onto the
  # goal's pixel (projected through the camera; hidden frames masked); the policy acts on pixels and proprioception
  keypoints: {methods: {vggt_dp: {keypoints: 8}}}
  # its variant: each keypoint relative to the hand's pixel (the proprioception's end effector projected through
  # the demos' fixed camera calibration), so the condition says where the goal is from the hand
  keypoints_hand: {methods: {vggt_dp: {keypoints: 8, keypoint_frame: hand}}}
  # item 2, a goal estimator from many labelled frames: a ridge from each frame's tokens to the goal's position,
  # fitted on 2,000 frames of 500 new episodes (the goal_frames stage: resets and random arm motions on seeds
  # 3000000.., apart from the demo and evaluation seeds) and fixed; its estimate joins the condition. This leaves
  # the paper's ten-demo data. Its control: the same ridge fitted on the ten demos' frames alone
  goal_frames: {methods: {vggt_dp: {goal_estimator: frames}}, goal_frames: {episodes: 500}}
  goal_demos: {methods: {vggt_dp: {goal_estimator: demos}}}
  # does the policy use a goal it is given? goal_frames without C_t: the views reach the condition only as the
  # estimate (3 numbers a frame) beside the state feature, so the policy cannot recall a demo from the tokens
  goal_frames_only: {methods: {vggt_dp: {goal_estimator: frames, token_condition: false}}, goal_frames: {episodes: 500}}
  # its 3/24 in reach's far band (the paper's design 0/24) is inside the intervals: two more training seeds on
  # other new seeds, pooled with it, to tell them apart
  goal_frames_only_seeds_23: {methods: {vggt_dp: {goal_estimator: frames, token_condition: false}},
                              goal_frames: {episodes: 500}, train: {seeds: [2, 3]}, eval: {seed: 600000}}
  # on stick-pull goal_frames_only lost the stick, not the goal (near it in a third of the episodes against three
  # quarters with C_t): the same estimator also estimating the object's position from the same frames, so that
  # the condition holds what the state policy's state holds about the scene (goal and object), read from pixels
  goal_object_frames_only: {methods: {vggt_dp: {goal_estimator: frames, estimate_object: true, token_condition: false}},
                            goal_frames: {episodes: 500}}
  # on stick-pull 21/40 against the paper design's 16/40 on the same new seeds (inside the intervals): two more
  # training seeds on other new seeds, pooled with it
  goal_object_frames_only_seeds_23: {methods: {vggt_dp: {goal_estimator: frames, estimate_object: true,
                                                         token_condition: false}},
                                     goal_frames: {episodes: 500}, train: {seeds: [2, 3]}, eval: {seed: 600000}}
