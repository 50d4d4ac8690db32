# $IKM1 as the lines of thesis Figure 4.1 show it: the TGNAV layout (empty
# fields after the mode and after the depth) with three beam ranges.
$IKM1,%hea:f06.2%,%pit:f+07.2%,%rol:f+07.2%,%erf%,%mod%,,%dep:f08.3%,,%bvx:/1000:f+05.2%,%bvy:/1000:f+05.2%,%br1:/100:f06.2%,%br2:/100:f06.2%,%br3:/100:f06.2%,%rvx:/1000:f+05.2%,%rvy:/1000:f+05.2%,%acx:f+09.5%,%acy:f+09.5%,%acz:f+09.5%,%gwx:f+09.5%,%gwy:f+09.5%,%gwz:f+09.5%
